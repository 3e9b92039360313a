"""Inclusive seq ranges [(lo, hi), ...]: how a fetch names the seqs it lacks, compactly."""
from __future__ import annotations

from collections.abc import Iterable

from protocol.keys import MAX_SEQ

SeqRange = tuple[int, int]


def to_ranges(seqs: Iterable[int]) -> tuple[SeqRange, ...]:
    """Sorted, merged inclusive ranges covering exactly `seqs`."""
    out: list[SeqRange] = []
    for seq in sorted(set(seqs)):
        if out and out[-1][1] == seq - 1:
            out[-1] = (out[-1][0], seq)
        else:
            out.append((seq, seq))
    return tuple(out)


def is_valid_seq(seq: object) -> bool:
    """A seq is a plain int in 0..MAX_SEQ, as protocol/keys.py numbers landmarks (bools are not seqs)."""
    return type(seq) is int and 0 <= seq <= MAX_SEQ


def valid_ranges(ranges: object, max_ranges: int) -> tuple[SeqRange, ...] | None:
    """`ranges` from a peer as a tuple of (lo, hi) with lo <= hi, or None when malformed or too many."""
    if not isinstance(ranges, (list, tuple)) or len(ranges) > max_ranges:
        return None
    out: list[SeqRange] = []
    for item in ranges:
        if not isinstance(item, (list, tuple)) or len(item) != 2:
            return None
        lo, hi = item
        if not (is_valid_seq(lo) and is_valid_seq(hi) and lo <= hi):
            return None
        out.append((lo, hi))
    return tuple(out)

