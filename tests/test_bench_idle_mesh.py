"""The idle-mesh benchmark runs real peers on 127.0.0.1 and prints both leases' figures (figures are its job)."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_bench_meshes_its_peers_and_prints_the_cpu_of_both_leases() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "tools.bench_idle_mesh", "--peers", "3", "--settle", "3", "--window", "1"],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=True,
    )
    rows = re.findall(r"lease.*?([\d.]+) cores, (\d+) links", result.stdout)
    assert len(rows) == 2, result.stdout
    for _, links in rows:
        assert int(links) >= 2, result.stdout  # three peers mesh: at least two links each time
    assert "ratio default/simulator" in result.stdout
