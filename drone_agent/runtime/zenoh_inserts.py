"""The Zenoh settings users write, as (config path, JSON5 value) inserts; free of the zenoh import.

The agent's config file (runtime/config.py, which must load without zenoh) and the command-line
tools' settings (runtime/zenoh_config.py) both describe a session this way.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Sequence

# The transport of a drone on a radio, used when no Zenoh config file is given (a file owns these):
# 8 KiB batches, not 64 KiB (a landmark is ~600 B, and Zenoh keeps up to 16 batches per link: in a
# 50-drone mesh each drone has ~80 links), and no shared-memory pool (the peers are other drones).
# 50 drones on one machine, a run each way: peak RSS per agent 397 -> 308 MB (PSS 307 -> 216).
# The data queue keeps Zenoh's default bytes (16 x 8 KiB = 2 x 64 KiB; batches are allocated as used):
# with 2 small batches, puts beyond 16 KiB in a burst were dropped (300 landmarks put at once lost
# some in 1 run of 6; none in 12 with 16). With it, a 50-drone run's peak RSS per agent: 325 MB (PSS 218).
LEAN_TRANSPORT = (
    ("transport/link/tx/batch_size", "8192"),
    ("transport/link/tx/queue/size/data", "16"),
    ("transport/link/rx/buffer_size", "16384"),
    ("transport/shared_memory/enabled", "false"),
)


def json5_inserts(mode: str, listen: Sequence[str], connect: Sequence[str], multicast_scouting: bool,
                  overrides: Iterable[tuple[str, str]] = (), lean_transport: bool = True) -> list[tuple[str, str]]:
    """Inserts in the order they apply: LEAN_TRANSPORT (unless a config file sets the transport), mode,
    endpoints (empty lists leave Zenoh's own choice), scouting; overrides come last."""
    inserts = list(LEAN_TRANSPORT) if lean_transport else []
    inserts.append(("mode", json.dumps(mode)))
    if listen:
        inserts.append(("listen/endpoints", json.dumps(list(listen))))
    if connect:
        inserts.append(("connect/endpoints", json.dumps(list(connect))))
    inserts.append(("scouting/multicast/enabled", json.dumps(multicast_scouting)))
    inserts.extend(overrides)
    return inserts
