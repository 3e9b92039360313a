"""The protocol benchmark script runs and prints both codecs' rows (figures are its job, not the test's)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "tools" / "bench_protocol.py"


def test_bench_prints_both_codecs_and_the_ratio() -> None:
    result = subprocess.run(
        [sys.executable, str(SCRIPT), "--count", "40", "--repeats", "1"],
        capture_output=True, text=True, timeout=120, check=True,
    )
    lines = result.stdout.splitlines()
    assert [line.split()[0] for line in lines[2:5]] == ["msgpack", "pydantic", "ratio"]
    assert lines[5].startswith("MAC beside a busy thread: ours ")
    ours_bytes = float(lines[2].split()[-1])
    json_bytes = float(lines[3].split()[-1])
    assert ours_bytes <= 600 < json_bytes
