"""Duplicate filter within one drone (paper III.B.1): drop a landmark too similar to one kept.

Kept descriptors live as zero-mean, unit-norm float32 rows in a preallocated bank that doubles when
full, so checking a newcomer against all of them is one matrix-vector product.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drone_agent.perception.descriptor import HISTOGRAM_BINS
from drone_agent.perception.similarity import normalised


@dataclass(frozen=True)
class FilterDecision:
    """Whether a descriptor was kept, and its closest kept match before it (index -1 if none)."""

    kept: bool
    best_index: int
    best_correlation: float


class DuplicateFilter:
    """Keeps a descriptor unless its correlation with a kept one exceeds `threshold` (paper: 0.7).

    With `radius_m`, a duplicate must also lie within that horizontal distance of the kept one: the
    same look at the same place is dropped, while a look-alike elsewhere (a field, a roof of the same
    colour) is kept, because across drones those repeats are what matches. Without it, the paper's
    look-only filter.
    """

    def __init__(self, length: int = HISTOGRAM_BINS**3, threshold: float = 0.7, capacity: int = 64,
                 radius_m: float | None = None) -> None:
        if length < 2 or capacity < 1:
            raise ValueError(f"length must be >= 2 and capacity >= 1, got {length}, {capacity}")
        if not -1.0 <= threshold <= 1.0:
            raise ValueError(f"threshold is a correlation in [-1, 1], got {threshold}")
        if radius_m is not None and not radius_m > 0:
            raise ValueError(f"radius_m must be > 0 or None, got {radius_m}")
        self.length, self.threshold, self.radius_m = length, float(threshold), radius_m
        self._bank = np.zeros((capacity, length), dtype=np.float32)
        self._places = np.zeros((capacity, 2), dtype=np.float64)
        self.kept = 0
        self.dropped = 0

    def admit(self, histogram: np.ndarray, position: np.ndarray | None = None) -> FilterDecision:
        """Compare one descriptor with every kept one; keep it (appending to the bank) unless a duplicate.

        `position` (north, east, ...) is required when the filter has a radius.
        """
        hist = np.asarray(histogram)
        if hist.shape != (self.length,) or not np.all(np.isfinite(hist)):
            raise ValueError(f"expected {self.length} finite histogram values, got shape {hist.shape}")
        place = self._place(position)
        row = normalised(hist)[0]
        best_index, best = -1, -1.0
        if self.kept:
            scores = self._bank[: self.kept] @ row
            if place is not None:
                far = np.hypot(*(self._places[: self.kept] - place).T) > self.radius_m
                scores = np.where(far, -1.0, scores)
            best_index = int(np.argmax(scores))
            best = float(scores[best_index])
        if best > self.threshold:
            self.dropped += 1
            return FilterDecision(False, best_index, best)
        if self.kept == len(self._bank):
            self._bank = np.concatenate([self._bank, np.zeros_like(self._bank)])
            self._places = np.concatenate([self._places, np.zeros_like(self._places)])
        self._bank[self.kept] = row
        if place is not None:
            self._places[self.kept] = place
        self.kept += 1
        return FilterDecision(True, best_index, best)

    def _place(self, position: np.ndarray | None) -> np.ndarray | None:
        if self.radius_m is None:
            return None
        if position is None:
            raise ValueError("this filter compares places: admit() needs the landmark's position")
        place = np.asarray(position, dtype=np.float64).reshape(-1)[:2]
        if place.shape != (2,) or not np.all(np.isfinite(place)):
            raise ValueError(f"position must hold finite north and east, got {position!r}")
        return place

    @property
    def bank(self) -> np.ndarray:
        """The kept descriptors as normalised rows (a read-only view)."""
        view = self._bank[: self.kept]
        view.flags.writeable = False
        return view
