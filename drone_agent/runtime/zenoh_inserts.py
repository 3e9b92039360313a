"""The Zenoh settings users write, as (config path, JSON5 value) inserts; free of the zenoh import.

The agent's config file (runtime/config.py, which must load without zenoh) and the command-line
tools' settings (runtime/zenoh_config.py) both describe a session this way.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Sequence


def json5_inserts(mode: str, listen: Sequence[str], connect: Sequence[str], multicast_scouting: bool,
                  overrides: Iterable[tuple[str, str]] = ()) -> list[tuple[str, str]]:
    """Inserts in the order they apply: empty endpoint lists leave Zenoh's own choice; overrides come last."""
    inserts = [("mode", json.dumps(mode))]
    if listen:
        inserts.append(("listen/endpoints", json.dumps(list(listen))))
    if connect:
        inserts.append(("connect/endpoints", json.dumps(list(connect))))
    inserts.append(("scouting/multicast/enabled", json.dumps(multicast_scouting)))
    inserts.extend(overrides)
    return inserts
