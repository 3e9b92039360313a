"""What the gossip core asks its caller to send: small immutable events drained with `next_action()`."""
from __future__ import annotations

from dataclasses import dataclass

from drone_agent.gossip.ranges import SeqRange


@dataclass(frozen=True, slots=True)
class Publish:
    """Put one of our own landmarks, already encoded, on `lm/<origin>/<seq>`."""

    origin: str
    seq: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class SendDigest:
    """Put our version vector (highest contiguous seq held per origin) on `digest/<agent>`."""

    version_vector: dict[str, int]


@dataclass(frozen=True, slots=True)
class Fetch:
    """Ask one peer's `sync/<peer>` queryable for the seqs of `origin` in the inclusive `ranges`."""

    peer: str
    origin: str
    ranges: tuple[SeqRange, ...]


Action = Publish | SendDigest | Fetch
