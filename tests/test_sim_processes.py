"""The simulator's drone processes: their peak memory is read from /proc by a watch beside the poll loop."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from tools.swarm_sim.processes import DroneProcess, MemoryWatch

HOLDS_MB = 60
CHILD = f"import time; block = bytearray({HOLDS_MB} << 20); block[::4096] = b'x' * len(block[::4096]); time.sleep(30)"


def test_the_memory_watch_counts_a_drone_and_its_child_while_the_caller_goes_on(tmp_path: Path) -> None:
    parent = subprocess.Popen([sys.executable, "-c",
                               f"import subprocess, sys, time; subprocess.Popen([sys.executable, '-c', {CHILD!r}]); "
                               "time.sleep(30)"], start_new_session=True)
    drone = DroneProcess("d000", tmp_path, process=parent)
    try:
        with MemoryWatch([drone], interval_s=0.05):
            for _ in range(200):  # bounded: 10 s
                if drone.peak_pss_mb > HOLDS_MB:
                    break
                time.sleep(0.05)
        assert drone.peak_rss_mb > HOLDS_MB and drone.peak_pss_mb > HOLDS_MB  # the child's block counts
        assert drone.peak_worker_rss_mb > HOLDS_MB > drone.peak_agent_rss_mb  # and is the child's
        assert drone.peak_rss_mb >= drone.peak_agent_rss_mb + drone.peak_worker_rss_mb - 1e-6
    finally:
        drone.kill()
    assert drone.exit_codes == [-9] and not drone.alive
