"""A live two-agent swarm for the swarm-map and zenoh-decoder tests: recorded flights replayed at
recorded speed by real `drone-agent` processes on tcp/127.0.0.1, multicast off.

Replaying at recorded speed keeps landmarks, digests and position changes coming while a test
watches. Waits are bounded; only the PIDs started here are stopped, with SIGTERM.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import zenoh

from agent_harness import client_config, free_port, listening, wait_for, write_key
from protocol import codec, models
from protocol.errors import ProtocolError
from protocol.keys import KeyKind, kind_wildcard, map_key

PROJECT_ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
SWARM = "sim"
AGENTS = ("d000", "d001")
FLIGHT_S = 40.0
FPS = 4.0
AGENT_SETTINGS = (
    "camera.hfov_deg=70",  # the simulator's camera
    "camera.realtime=true",
    "mavlink.realtime=true",
    "mapping.rebuild_interval_s=0.5",
    "gossip.digest_min_interval_s=0.3",
    "gossip.digest_max_interval_s=2",
)


def record_flights(out: Path) -> Path:
    """Record the two simulated flights (frames + .tlog each) once into `out`."""
    from tools.swarm_sim.fleet import plan_fleet
    from tools.swarm_sim.layout import area_layout
    from tools.swarm_sim.recording import record_flight
    from tools.swarm_sim.world import world_info_for, write_world

    if not (out / "done").exists():
        out.mkdir(parents=True, exist_ok=True)
        write_world(out / "world.npy", world_info_for(area_layout(len(AGENTS)), 1))
        for plan in plan_fleet(len(AGENTS), 1, FLIGHT_S):
            record_flight(plan, out / "world.npy", out / plan.name, FLIGHT_S, FPS)
        (out / "done").write_text("ok")
    return out


@dataclass
class LiveSwarm:
    """The running swarm: where to connect, the key, and a test-side session that reads it with the codec."""

    ports: tuple[int, ...]
    key_file: Path
    key: bytes
    session: zenoh.Session
    logs: tuple[Path, ...]

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.ports[0]}"

    def flags(self) -> list[str]:
        """swarm-map's connection flags for this swarm (a generous reply timeout: the machine is shared)."""
        return ["--connect", self.endpoint, "--swarm", SWARM, "--key-file", str(self.key_file), "--timeout", "5"]

    def _get(self, selector: str) -> list[models.Message]:
        out = []
        for reply in self.session.get(selector, timeout=3.0, target=zenoh.QueryTarget.ALL):
            if reply.ok is not None:
                try:
                    out.append(codec.decode(reply.ok.payload.to_bytes(), self.key, swarm=SWARM,
                                            keyexpr=str(reply.ok.key_expr)))
                except ProtocolError:
                    continue
        return out

    def statuses(self) -> dict[str, models.Status]:
        return {m.agent: m for m in self._get(kind_wildcard(SWARM, KeyKind.STATUS)) if isinstance(m, models.Status)}

    def map_of(self, agent: str) -> models.GlobalMap | None:
        maps = [m for m in self._get(map_key(SWARM, agent)) if isinstance(m, models.GlobalMap)]
        return maps[0] if maps else None

    def log_tail(self) -> str:
        return "\n".join(log.read_text(errors="replace")[-1500:] for log in self.logs if log.exists())


@contextmanager
def live_swarm(root: Path, flights: Path) -> Iterator[LiveSwarm]:
    """Start both agents, wait (bounded) until each reports an own landmark and sees its peer; stop them after."""
    key_file = root / "swarm.key"
    key = write_key(key_file)
    ports = tuple(free_port() for _ in AGENTS)
    processes: list[subprocess.Popen[bytes]] = []
    logs = tuple(root / f"{name}.log" for name in AGENTS)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("NOTIFY_SOCKET", None)
    try:
        for index, name in enumerate(AGENTS):
            seed = [] if index == 0 else ["--connect", f"tcp/127.0.0.1:{ports[0]}"]
            settings = [flag for setting in AGENT_SETTINGS for flag in ("--set", setting)]
            with logs[index].open("wb") as log:
                processes.append(subprocess.Popen(
                    [str(BIN / "drone-agent"), "--agent-id", name, "--swarm", SWARM, "--key-file", str(key_file),
                     "--state-dir", str(root / f"state-{name}"), "--camera", str(flights / name / "frames"),
                     "--mavlink", str(flights / name / "flight.tlog"), "--listen", f"tcp/127.0.0.1:{ports[index]}",
                     *seed, "--no-multicast", "--log-level", "INFO", *settings],
                    cwd=PROJECT_ROOT, env=env, stdout=log, stderr=subprocess.STDOUT))
            if index == 0:
                assert wait_for(lambda: listening(ports[0]), 30.0), f"agent {name} never listened"
        session = zenoh.open(client_config(ports[0]))
        try:
            swarm = LiveSwarm(ports, key_file, key, session, logs)
            ready = wait_for(lambda: _ready(swarm.statuses()), 45.0, 0.3)
            assert ready, f"agents never reported landmarks: {swarm.statuses()}\n{swarm.log_tail()}"
            yield swarm
        finally:
            session.close()
    finally:
        for process in processes:
            stop_process(process)


def _ready(statuses: dict[str, models.Status]) -> bool:
    return set(statuses) == set(AGENTS) and all(
        s.own_landmarks > 0 and s.peers_seen and s.map_hash and s.position is not None for s in statuses.values())


def stop_process(process: subprocess.Popen[bytes], signum: int = signal.SIGTERM) -> int:
    """Stop one process we started (by PID): `signum`, then SIGKILL after 15 s; its exit code."""
    if process.poll() is None:
        process.send_signal(signum)
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)
    return int(process.returncode)
