"""The mapping layer's own landmark record: who saw it, where (origin's local NED frame), what it looks like."""
from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

HISTOGRAM_BINS = 512
MAX_ABS_POSITION_M = 1.0e7  # beyond any flight; keeps every fit and residual finite
_ORIGIN_ID = re.compile(r"^[a-z0-9_-]{1,64}$")


@dataclass(frozen=True, eq=False)
class MapLandmark:
    """One immutable landmark: (origin, seq) identifies it; position is NED metres in the origin's frame."""

    origin: str
    seq: int
    position: np.ndarray
    histogram: np.ndarray

    def __post_init__(self) -> None:
        if not _is_origin_id(self.origin):
            raise ValueError(f"origin must match [a-z0-9_-]{{1,64}}, got {self.origin!r}")
        if isinstance(self.seq, bool) or not isinstance(self.seq, (int, np.integer)) or self.seq < 0:
            raise ValueError(f"seq must be a non-negative int, got {self.seq!r}")
        position = np.array(self.position, dtype=np.float64).reshape(-1)
        coordinates = position.tolist()  # three Python floats: checked in a third of numpy's time
        if len(coordinates) != 3 or not all(map(math.isfinite, coordinates)):
            raise ValueError(f"position must be 3 finite numbers, got {self.position!r}")
        if max(map(abs, coordinates)) > MAX_ABS_POSITION_M:
            raise ValueError(f"position must lie within {MAX_ABS_POSITION_M:g} m of the origin, got {position}")
        histogram = np.asarray(self.histogram)
        if histogram.shape != (HISTOGRAM_BINS,) or histogram.dtype != np.uint8:
            raise ValueError(f"histogram must be uint8 of shape ({HISTOGRAM_BINS},), got "
                             f"{histogram.dtype} {histogram.shape}")
        position.setflags(write=False)
        histogram = histogram.copy()
        histogram.setflags(write=False)
        object.__setattr__(self, "seq", int(self.seq))
        object.__setattr__(self, "position", position)
        object.__setattr__(self, "histogram", histogram)

    @property
    def key(self) -> tuple[str, int]:
        """The landmark's identity across the swarm."""
        return (self.origin, self.seq)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MapLandmark):
            return NotImplemented
        return (self.key == other.key and np.array_equal(self.position, other.position)
                and np.array_equal(self.histogram, other.histogram))

    def __hash__(self) -> int:
        return hash(self.key)


def landmark_batch(origins: Sequence[str], seqs: Sequence[int], positions: np.ndarray,
                   histograms: np.ndarray) -> list[MapLandmark]:
    """MapLandmark(origins[i], seqs[i], positions[i], histograms[i]) for every i, checked over whole arrays.

    Each landmark's position and histogram are read-only rows of one copy of the batch's arrays, not a
    copy each: a map worker takes thousands of landmarks at once, and one by one they cost 15 µs each.
    A bad row raises the constructor's error, naming it (checked_columns).
    """
    seq_column, positions, histograms = checked_columns(origins, seqs, positions, histograms)
    positions, histograms = positions.copy(), histograms.copy()
    positions.setflags(write=False)
    histograms.setflags(write=False)
    return [_checked(*fields) for fields in zip(origins, seq_column.tolist(), positions, histograms)]


def checked_columns(origins: Sequence[str], seqs: Sequence[int], positions: np.ndarray, histograms: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A batch's seqs (int64), positions (float64) and histograms (uint8) as arrays, each row checked as
    MapLandmark checks one (whole arrays at once; a batch with any bad row is built one by one, so the
    constructor's error names it)."""
    positions = np.asarray(positions, dtype=np.float64)
    histograms = np.asarray(histograms)
    if _valid_batch(origins, seqs, positions, histograms):
        return np.array(seqs, dtype=np.int64).reshape(-1), positions, histograms
    landmarks = [MapLandmark(*fields) for fields in zip(origins, seqs, positions, histograms, strict=True)]
    return (np.array([lm.seq for lm in landmarks], dtype=np.int64),
            np.array([lm.position for lm in landmarks], dtype=np.float64).reshape(-1, 3),
            np.array([lm.histogram for lm in landmarks], dtype=np.uint8).reshape(-1, HISTOGRAM_BINS))


def _valid_batch(origins: Sequence[str], seqs: Sequence[int], positions: np.ndarray, histograms: np.ndarray) -> bool:
    """What MapLandmark checks of one landmark, for every row at once (only plain ints for seqs).

    Each distinct origin is matched once; all must be strings first, or set() would raise on one.
    """
    count = len(origins)
    return (len(seqs) == count and positions.shape == (count, 3)
            and histograms.dtype == np.uint8 and histograms.shape == (count, HISTOGRAM_BINS)
            and all(isinstance(origin, str) for origin in origins) and all(map(_is_origin_id, set(origins)))
            and all(type(seq) is int and seq >= 0 for seq in seqs)
            and bool(np.isfinite(positions).all()) and float(np.abs(positions).max(initial=0.0)) <= MAX_ABS_POSITION_M)


def _is_origin_id(origin: object) -> bool:
    return isinstance(origin, str) and _ORIGIN_ID.match(origin) is not None


def _checked(origin: str, seq: int, position: np.ndarray, histogram: np.ndarray) -> MapLandmark:
    """A landmark from fields landmark_batch has checked and frozen: no second check, no copy."""
    landmark = object.__new__(MapLandmark)
    object.__setattr__(landmark, "origin", origin)
    object.__setattr__(landmark, "seq", seq)
    object.__setattr__(landmark, "position", position)
    object.__setattr__(landmark, "histogram", histogram)
    return landmark
