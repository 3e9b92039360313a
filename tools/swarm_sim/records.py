"""What each agent published, counted exactly from its own state file: descriptors and pair hints.

The report's byte minimum is "every descriptor once to every agent"; the agents' status counts
descriptors only, so the sizes (and the hints riding the same stream) are read where they are
committed. Read-only, after the agents stopped.
"""
from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from pathlib import Path

from protocol.codec import open_unverified
from protocol.errors import ProtocolError
from protocol.models import MessageKind


@dataclass(frozen=True)
class OwnRecords:
    """An agent's own records by kind: how many, and their encoded bytes."""

    descriptors: int = 0
    descriptor_bytes: int = 0
    hints: int = 0
    hint_bytes: int = 0


def read_own_records(state_file: Path) -> OwnRecords:
    """Count the own records in an agent's state file; an absent or unreadable file counts nothing."""
    if not state_file.exists():
        return OwnRecords()
    counts = {MessageKind.DESCRIPTOR: [0, 0], MessageKind.PAIR_HINT: [0, 0]}
    try:
        with sqlite3.connect(f"file:{state_file}?mode=ro", uri=True) as db:
            for (blob,) in db.execute("SELECT blob FROM own_landmark"):
                try:
                    kind = open_unverified(bytes(blob))[2]
                except ProtocolError:
                    continue
                if kind in counts:
                    counts[kind][0] += 1
                    counts[kind][1] += len(blob)
    except sqlite3.Error:
        return OwnRecords()
    (descriptors, descriptor_bytes), (hints, hint_bytes) = counts[MessageKind.DESCRIPTOR], counts[MessageKind.PAIR_HINT]
    return OwnRecords(descriptors, descriptor_bytes, hints, hint_bytes)
