"""A hostile peer: puts random and mangled bytes on the swarm's landmark and digest keys until stopped.

`python -m tools.swarm_sim.flooder RUN_DIR NAME`. Honest agents must drop and count every one of
these without a crash and without a change to their maps.
"""
from __future__ import annotations

import random
import signal
import sys
import threading
from pathlib import Path

import zenoh

from drone_agent.runtime.zenoh_config import config_from_inserts
from protocol.keys import digest_key, landmark_key
from tools.swarm_sim.runfile import RunFile


def payloads(rng: random.Random) -> bytes:
    """Random bytes, or a msgpack-looking prefix with garbage after it."""
    size = rng.choice((0, 1, 16, 600, 5000))
    body = rng.randbytes(size)
    return bytes([0x95, 0x01]) + body if rng.random() < 0.5 else body


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    run = RunFile.load(Path(args[0]))
    node = run.nodes[args[1]]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    inserts = [("mode", f'"{node.zenoh_mode}"'), ("connect/endpoints", str(node.connect).replace("'", '"')),
               ("listen/endpoints", str(node.listen).replace("'", '"')), ("scouting/multicast/enabled", "false")]
    rng = random.Random(node.index)
    period = 1.0 / run.scenario.faults.flood_rate_hz
    with zenoh.open(config_from_inserts(inserts)) as session:
        n = 0
        while not stop.wait(period):
            key = landmark_key(run.swarm, "d000", n % 500) if n % 2 else digest_key(run.swarm, args[1])
            session.put(key, payloads(rng))
            n += 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
