"""The mapping benchmark runs and prints every case (figures are its job, not the test's)."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_bench_prints_the_pairwise_swarm_matching_rebuild_and_incremental_rows() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "tools.bench_mapping", "--held", "300", "--origins", "4", "--repeats", "1",
         "--swarm", "6x20"], cwd=ROOT, capture_output=True, text=True, timeout=240, check=True,
    )
    lines = result.stdout.splitlines()
    assert [line.split()[0] for line in lines] == ["pairwise", "cached", "swarm", "swarm", "match", "full",
                                                   "incremental"]
    agreed = re.search(r"same decisions in (\d+) of (\d+)", lines[0])
    assert agreed is not None and agreed.group(1) == agreed.group(2) == "15", lines[0]
    # hint mode without hints: only the searcher's 5 pairs are examined, not all 15
    same_maps = re.search(r"6 origins .*\(5 pairs re-matched.*same map in (\d+) of (\d+) builds", lines[1])
    assert same_maps is not None and same_maps.group(1) == same_maps.group(2) == "1", lines[1]
    assert "6 origins x 20 descriptors" in lines[2] and "re-RANSAC'd" in lines[3]
