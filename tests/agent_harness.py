"""Test harness for whole-agent tests: recorded flights, agents as real OS processes, and a Zenoh
client that reads their status and maps the way an operator would (a `get`, decoded by protocol.codec).

Everything is real: `python -m drone_agent` processes, Zenoh on tcp/127.0.0.1 with multicast scouting
off, SQLite state files read back read-only. Waits are bounded; only the PIDs started here are stopped.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Self

import zenoh

from protocol import codec, models
from protocol.errors import ProtocolError
from protocol.keys import KeyKind, kind_wildcard

PROJECT_ROOT = Path(__file__).resolve().parent.parent
SWARM = "itest"
FLEET_SEED = 3
FLIGHT_S = 40.0
FLIGHT_FPS = 4.0
FLEET_SIZE = 4
SETTLE_S = 150.0  # a bound, not an expectation: ~5-15 s here, minutes when others load the 2 cores
BOUND_S = 120.0  # the bound on any other wait (an agent coming up, a source recovering): seconds here
# Fast anti-entropy and map rebuilds, so a test's swarm settles in seconds.
FAST_SETTINGS: dict[str, dict[str, Any]] = {
    "gossip": {"digest_min_interval_s": 0.3, "digest_max_interval_s": 2.0, "fetch_timeout_s": 2.0},
    "mapping": {"rebuild_interval_s": 0.5},
    "camera": {"hfov_deg": 70.0},  # the simulator's camera
}


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port nobody listens on right now (TCP by default)."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def write_key(path: Path, key: bytes | None = None, mode: int = 0o600) -> bytes:
    """A swarm key file: 32 random bytes unless given, with `mode` (600: only the owner may read)."""
    key = os.urandom(32) if key is None else key
    path.write_bytes(key)
    path.chmod(mode)
    return key


def record_fleet(out: Path) -> dict[str, Path]:
    """Record FLEET_SIZE simulated flights (frames folder + .tlog each) once; drone name -> its folder."""
    from tools.swarm_sim.fleet import plan_fleet
    from tools.swarm_sim.layout import area_layout
    from tools.swarm_sim.recording import record_flight
    from tools.swarm_sim.world import world_info_for, write_world

    done = out / "done"
    plans = plan_fleet(FLEET_SIZE, FLEET_SEED, FLIGHT_S)
    if not done.exists():
        out.mkdir(parents=True, exist_ok=True)
        write_world(out / "world.npy", world_info_for(area_layout(FLEET_SIZE), FLEET_SEED))
        for plan in plans:
            record_flight(plan, out / "world.npy", out / plan.name, FLIGHT_S, FLIGHT_FPS)
        done.write_text("ok")
    return {plan.name: out / plan.name for plan in plans}


def toml_value(value: object) -> str:
    """A TOML literal for the few value types a test config needs."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(item) for item in value) + "]"
    return json.dumps(str(value))


def write_config(path: Path, sections: dict[str, dict[str, Any]]) -> Path:
    """A TOML config file from {section: {key: value}}."""
    lines = []
    for section, values in sections.items():
        lines.append(f"[{section}]")
        lines.extend(f"{key} = {toml_value(value)}" for key, value in values.items())
        lines.append("")
    path.write_text("\n".join(lines))
    return path


def merge(base: dict[str, dict[str, Any]], extra: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Sections of `base` updated key by key with `extra`."""
    out = {section: dict(values) for section, values in base.items()}
    for section, values in extra.items():
        out.setdefault(section, {}).update(values)
    return out


@dataclass
class AgentProcess:
    """One `python -m drone_agent` process; its config, log and state live under `home`."""

    name: str
    home: Path
    key_file: Path
    port: int
    seeds: list[int]
    camera: str
    mavlink: str
    extra: dict[str, dict[str, Any]] = field(default_factory=dict)
    env: dict[str, str] = field(default_factory=dict)
    process: subprocess.Popen[bytes] | None = None
    starts: int = 0

    @property
    def state_dir(self) -> Path:
        return self.home / "state"

    @property
    def log_path(self) -> Path:
        return self.home / f"agent-{self.starts}.log"

    def sections(self) -> dict[str, dict[str, Any]]:
        base = {
            "agent": {"id": self.name, "swarm": SWARM, "key_file": str(self.key_file),
                      "state_dir": str(self.state_dir)},
            "camera": {"source": self.camera},
            "mavlink": {"connection": self.mavlink},
            "zenoh": {"listen": [f"tcp/127.0.0.1:{self.port}"],
                      "connect": [f"tcp/127.0.0.1:{p}" for p in self.seeds if p != self.port],
                      "multicast_scouting": False},
        }
        return merge(merge(base, FAST_SETTINGS), self.extra)

    def start(self, *flags: str) -> AgentProcess:
        """Write the config and start the process (stdout and stderr to a log file)."""
        assert self.process is None or self.process.poll() is not None, "already running"
        self.home.mkdir(parents=True, exist_ok=True)
        config = write_config(self.home / "agent.toml", self.sections())
        self.starts += 1
        inherited = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")}
        env = {**inherited, "PYTHONUNBUFFERED": "1", **self.env}
        with self.log_path.open("wb") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "drone_agent", "--config", str(config), *flags],
                cwd=PROJECT_ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
            )
        return self

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def kill9(self) -> None:
        """SIGKILL our own process (a crash: nothing is flushed) and reap it."""
        assert self.process is not None
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=10)

    def terminate(self, timeout_s: float = BOUND_S) -> int:
        """SIGTERM, then SIGKILL if it has not exited within `timeout_s`; the exit code."""
        if self.process is None:
            return 0
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.process.send_signal(signal.SIGKILL)
                self.process.wait(timeout=10)
        return int(self.process.returncode)

    @property
    def replayed(self) -> bool:
        """True once this run's recorded camera ended and its last landmarks were published.

        The agent logs this after the pipeline's final drops; the camera's health says "ended" as
        soon as the reader has read the last file, while frames may still wait in the pipeline.
        """
        return "camera source ended" in self.log_text()

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""


@contextmanager
def running(agents: list[AgentProcess]) -> Iterator[list[AgentProcess]]:
    """Stop every agent of the list on the way out, whatever happened (SIGTERM, then SIGKILL)."""
    try:
        yield agents
    finally:
        for agent in agents:
            agent.terminate()


def listening(port: int) -> bool:
    """True when something accepts TCP connections on 127.0.0.1:`port` (an agent's Zenoh listener)."""
    with socket.socket() as probe:
        return probe.connect_ex(("127.0.0.1", port)) == 0


def client_config(port: int) -> zenoh.Config:
    """A Zenoh client session on one agent's endpoint, loopback only, no multicast."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


class Operator:
    """An operator's Zenoh client: reads status/* and map/* with a `get`, decodes with the swarm key."""

    def __init__(self, port: int, key: bytes, swarm: str = SWARM) -> None:
        self.key = key
        self.swarm = swarm
        assert wait_for(lambda: listening(port), BOUND_S, 0.1), f"nobody listens on 127.0.0.1:{port}"
        self.session = zenoh.open(client_config(port))

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.session.close()  # type: ignore[no-untyped-call]

    def _get(self, kind: KeyKind, key: bytes | None = None) -> list[models.Message]:
        out = []
        replies = self.session.get(kind_wildcard(self.swarm, kind), timeout=3.0,
                                   target=zenoh.QueryTarget.ALL)
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                out.append(codec.decode(reply.ok.payload.to_bytes(), key or self.key, swarm=self.swarm,
                                        keyexpr=str(reply.ok.key_expr)))
            except ProtocolError:  # a reply signed with another key (the rogue peer) is not ours to read
                continue
        return out

    def statuses(self, key: bytes | None = None) -> dict[str, models.Status]:
        """Every reachable agent's status (those signed with `key`, the swarm key by default)."""
        return {m.agent: m for m in self._get(KeyKind.STATUS, key) if isinstance(m, models.Status)}

    def maps(self) -> dict[str, models.GlobalMap]:
        """Every reachable agent's global-map snapshot."""
        return {m.agent: m for m in self._get(KeyKind.MAP) if isinstance(m, models.GlobalMap)}

    def get_raw(self, selector: str, payload: bytes | None = None) -> list[tuple[str, bytes]]:
        """The (key, payload) replies to `selector` (asked with `payload`), undecoded."""
        replies = self.session.get(selector, payload=payload, timeout=3.0, target=zenoh.QueryTarget.ALL)
        return [(str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in replies if r.ok is not None]

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)


def wait_for(predicate: Callable[[], object], timeout_s: float, every_s: float = 0.3) -> object:
    """Poll `predicate` until it returns something truthy or `timeout_s` passes; its last value."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value or time.monotonic() >= deadline:
            return value
        time.sleep(every_s)


def converged(statuses: dict[str, models.Status], agents: list[AgentProcess], absent: int = 0) -> bool:
    """All `agents` report, finished their replays, hold every landmark published (theirs, plus
    `absent` ones of origins that are down) and one map hash."""
    if not all(agent.name in statuses and agent.replayed for agent in agents):
        return False
    chosen = [statuses[agent.name] for agent in agents]
    total = sum(s.own_landmarks for s in chosen) + absent
    return (
        total > 0
        and all(s.own_landmarks + s.peer_landmarks == total for s in chosen)
        and len({s.map_hash for s in chosen}) == 1
        and chosen[0].map_hash != ""
    )


def describe(statuses: dict[str, models.Status]) -> str:
    """One line per agent, for assertion messages."""
    return "; ".join(
        f"{s.agent}: own={s.own_landmarks} peers={s.peer_landmarks} hash={s.map_hash[:10]} "
        f"camera={s.sources['camera'].detail!r} rejected={dict(s.rejected)}"
        for s in statuses.values()
    )


def held_blobs(state_dir: Path) -> dict[tuple[str, int], bytes]:
    """Every landmark in an agent's SQLite state, (origin, seq) -> encoded descriptor, read-only."""
    path = state_dir / "state.sqlite3"
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        agent = db.execute("SELECT value FROM meta WHERE key = 'agent_id'").fetchone()[0]
        held = {(agent, int(seq)): bytes(blob) for seq, blob in db.execute("SELECT seq, blob FROM own_landmark")}
        held.update({(origin, int(seq)): bytes(blob)
                     for origin, seq, blob in db.execute("SELECT origin, seq, blob FROM peer_landmark")})
    finally:
        db.close()
    return held


def expected_hash(blobs: dict[tuple[str, int], bytes], key: bytes) -> str:
    """The global-map hash of a set of records (descriptors and pair hints), built here in one go with
    the default mapping settings, as an observer that searches nothing: the agents' maps are a pure
    function of the set they hold, however it arrived."""
    from drone_agent.mapping import GlobalMapBuilder
    from drone_agent.runtime.config import MappingSection
    from drone_agent.runtime.map_service import landmark_row, mapping_params, to_map_hint
    from drone_agent.runtime.map_worker import to_map_landmark

    builder = GlobalMapBuilder(mapping_params(MappingSection()), searcher="observer")
    landmarks, hints = [], []
    for (origin, seq), blob in sorted(blobs.items()):
        record = codec.decode(blob, key, swarm=SWARM, keyexpr=f"swarm/{SWARM}/lm/{origin}/{seq}")
        if isinstance(record, models.PairHint):
            hints.append(to_map_hint(record))
            continue
        assert isinstance(record, models.LandmarkDescriptor)
        landmark = to_map_landmark(landmark_row(record))
        assert landmark is not None
        landmarks.append(landmark)
    builder.add(landmarks)
    builder.add_hints(hints)
    return builder.build().digest


def is_landmark(blob: bytes, key: bytes) -> bool:
    """True for an encoded landmark descriptor, False for a pair hint (both ride an origin's lm stream)."""
    return isinstance(codec.decode(blob, key, swarm=SWARM), models.LandmarkDescriptor)


def landmark_count(blobs: dict[tuple[str, int], bytes], key: bytes) -> int:
    """How many of a set of records are landmark descriptors (the rest are pair hints)."""
    return sum(is_landmark(blob, key) for blob in blobs.values())


def holds(state_dir: Path, count: int, key: bytes) -> bool:
    """True when the agent's SQLite state holds exactly `count` landmarks. Its pair hints are not
    counted: they ride the same table, but a status counts landmarks only."""
    return landmark_count(held_blobs(state_dir), key) == count


def same_records(agents: list[AgentProcess]) -> bool:
    """True when every agent's SQLite state holds the same records, pair hints included."""
    return len({frozenset(held_blobs(agent.state_dir)) for agent in agents}) == 1


def settle(operator: Operator, agents: list[AgentProcess], absent: int = 0,
           timeout_s: float = SETTLE_S) -> dict[str, models.Status]:
    """Wait (bounded) until `agents` converge on the full set: every landmark held and in SQLite, the
    same pair hints in every SQLite, and every status showing the hash of that whole set (a map built
    before the last arrivals does not count). Their statuses; asserts on failure with what each agent
    reports."""
    statuses = wait_for(lambda: (s := operator.statuses()) and converged(s, agents, absent) and s, timeout_s)
    assert statuses, f"no convergence within {timeout_s}s: {describe(operator.statuses())}"
    total = sum(statuses[a.name].own_landmarks for a in agents) + absent  # type: ignore[index]
    for agent in agents:  # peers' landmarks reach SQLite in batches, every 0.25 s
        assert wait_for(partial(holds, agent.state_dir, total, operator.key), BOUND_S, 0.1), agent.name
    # A pair hint a search found just now may still be on its way to the others.
    assert wait_for(partial(same_records, agents), BOUND_S, 0.1), "the agents' states hold different pair hints"
    full = expected_hash(held_blobs(agents[0].state_dir), operator.key)

    def on_full_map() -> dict[str, models.Status] | None:
        now = operator.statuses()
        fresh = converged(now, agents, absent) and all(now[a.name].map_hash == full for a in agents)
        return now if fresh else None

    settled = wait_for(on_full_map, timeout_s)
    assert settled, f"maps never reached the full set's hash {full}: {describe(operator.statuses())}"
    return settled  # type: ignore[return-value]
