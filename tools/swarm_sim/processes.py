"""The drone processes of a run: started, killed and restarted by PID, their CPU and peak memory read from /proc.

A drone is its agent process and the agent's children (its map worker): CPU and memory count them all,
and a kill -9 takes them all down, as a power cut would.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


@dataclass
class DroneProcess:
    """One drone's OS process (and the CPU its earlier, killed incarnations used)."""

    name: str
    run_dir: Path
    module: str = "tools.swarm_sim.drone"
    process: subprocess.Popen[bytes] | None = None
    earlier_cpu_s: float = 0.0
    peak_rss_mb: float = 0.0
    peak_agent_rss_mb: float = 0.0  # the agent process alone
    peak_worker_rss_mb: float = 0.0  # its children (the map worker) alone
    peak_pss_mb: float = 0.0  # the process's fair share of shared pages: what N agents really cost
    starts: int = 0
    exit_codes: list[int] = field(default_factory=list)

    def start(self) -> None:
        log = (self.run_dir / "agents" / self.name / "agent.log").open("ab")
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", MAVLINK20="1")
        self.process = subprocess.Popen(
            [sys.executable, "-m", self.module, str(self.run_dir), self.name],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
        log.close()
        self.starts += 1

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    @property
    def died(self) -> int | None:
        """The exit code of a process that ended by itself (not stopped or killed by us), else None."""
        return self.process.poll() if self.process is not None else None

    def sample(self) -> None:
        """Fold the current peak memory into the record: the sum of the drone's processes' own
        high-water marks (VmHWM), the agent's and its children's apart, and their current PSS."""
        process = self.process  # the memory watch's thread reads it while the simulator may restart it
        if process is not None and process.poll() is None:
            pids = _tree(process.pid)
            marks = [_field_kb(f"/proc/{p}/status", "VmHWM") / 1024.0 for p in pids]
            self.peak_rss_mb = max(self.peak_rss_mb, sum(marks))
            self.peak_agent_rss_mb = max(self.peak_agent_rss_mb, marks[0])
            self.peak_worker_rss_mb = max(self.peak_worker_rss_mb, sum(marks[1:]))
            self.peak_pss_mb = max(self.peak_pss_mb,
                                   sum(_field_kb(f"/proc/{p}/smaps_rollup", "Pss") for p in pids) / 1024.0)

    def cpu_s(self) -> float:
        """CPU seconds (user + system) of every incarnation so far, its processes' together."""
        current = _tree_cpu_s(self.process.pid) if self.alive and self.process is not None else 0.0
        return self.earlier_cpu_s + current

    def kill(self) -> None:
        """SIGKILL to the drone's every process, as a crash or a power cut would."""
        if self.alive and self.process is not None:
            self.sample()
            self.earlier_cpu_s += _tree_cpu_s(self.process.pid)
            for child in _tree(self.process.pid)[1:]:
                _kill(child)
            self.process.send_signal(signal.SIGKILL)
            self.exit_codes.append(self.process.wait())
            self.process = None

    def ask_to_stop(self) -> None:
        """SIGTERM (its CPU so far is booked first), without waiting: many drones stop side by side."""
        if self.alive and self.process is not None:
            self.sample()
            self.earlier_cpu_s += _tree_cpu_s(self.process.pid)
            self.process.send_signal(signal.SIGTERM)

    def wait_stopped(self, deadline: float) -> int | None:
        """Wait until `deadline` (monotonic) for the exit, then SIGKILL. The exit code (None if never started)."""
        if self.process is None:
            return None
        try:
            code = self.process.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self.process.kill()
            code = self.process.wait()
        self.exit_codes.append(code)
        self.process = None
        return code


class MemoryWatch:
    """Samples the drones' memory every `interval_s` on a thread of its own, until the block ends.

    Reading 100 busy processes' smaps_rollup (for their PSS) took ~20 s during a 50-drone flight:
    in the simulator's poll loop, it held the progress line and the faults up that long."""

    def __init__(self, drones: Iterable[DroneProcess], interval_s: float) -> None:
        self.drones, self.interval_s = list(drones), interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="memory-watch", daemon=True)

    def __enter__(self) -> MemoryWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.is_set():
            for drone in self.drones:
                if self._stop.is_set():
                    return
                drone.sample()
            self._stop.wait(self.interval_s)


def _tree(pid: int) -> list[int]:
    """`pid` and its descendants (Linux /proc .../children), parents first."""
    out, todo = [], [pid]
    while todo:
        current = todo.pop()
        out.append(current)
        try:
            todo.extend(int(child) for child in Path(f"/proc/{current}/task/{current}/children").read_text().split())
        except OSError:
            pass
    return out


def _tree_cpu_s(pid: int) -> float:
    """CPU seconds of `pid` and its live descendants, and of the children they have reaped."""
    total = 0
    for member in _tree(pid):
        try:
            fields = Path(f"/proc/{member}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += sum(int(value) for value in fields[11:15])  # utime, stime, cutime, cstime
    return total / CLOCK_TICKS


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _field_kb(path: str, key: str) -> float:
    try:
        for line in Path(path).read_text().splitlines():
            if line.startswith(key + ":"):
                return float(line.split()[1])
    except OSError:
        pass
    return 0.0
