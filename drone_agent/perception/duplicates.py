"""Duplicate filter within one drone (paper III.B.1): drop a landmark too similar to one kept.

Kept descriptors live as zero-mean, unit-norm float32 rows in a preallocated bank that doubles when
full, so checking a newcomer against all of them is one matrix-vector product.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drone_agent.perception.descriptor import HISTOGRAM_BINS, normalised


@dataclass(frozen=True)
class FilterDecision:
    """Whether a descriptor was kept, and its closest kept match before it (index -1 if none)."""

    kept: bool
    best_index: int
    best_correlation: float


class DuplicateFilter:
    """Keeps a descriptor unless its correlation with a kept one exceeds `threshold` (paper: 0.7)."""

    def __init__(self, length: int = HISTOGRAM_BINS**3, threshold: float = 0.7, capacity: int = 64) -> None:
        if length < 2 or capacity < 1:
            raise ValueError(f"length must be >= 2 and capacity >= 1, got {length}, {capacity}")
        if not -1.0 <= threshold <= 1.0:
            raise ValueError(f"threshold is a correlation in [-1, 1], got {threshold}")
        self.length, self.threshold = length, float(threshold)
        self._bank = np.zeros((capacity, length), dtype=np.float32)
        self.kept = 0
        self.dropped = 0

    def admit(self, histogram: np.ndarray) -> FilterDecision:
        """Compare one descriptor with every kept one; keep it (appending to the bank) unless a duplicate."""
        hist = np.asarray(histogram)
        if hist.shape != (self.length,) or not np.all(np.isfinite(hist)):
            raise ValueError(f"expected {self.length} finite histogram values, got shape {hist.shape}")
        row = normalised(hist)[0]
        best_index, best = -1, -1.0
        if self.kept:
            scores = self._bank[: self.kept] @ row
            best_index = int(np.argmax(scores))
            best = float(scores[best_index])
        if best > self.threshold:
            self.dropped += 1
            return FilterDecision(False, best_index, best)
        if self.kept == len(self._bank):
            grown = np.zeros((2 * len(self._bank), self.length), dtype=np.float32)
            grown[: self.kept] = self._bank
            self._bank = grown
        self._bank[self.kept] = row
        self.kept += 1
        return FilterDecision(True, best_index, best)

    @property
    def bank(self) -> np.ndarray:
        """The kept descriptors as normalised rows (a read-only view)."""
        view = self._bank[: self.kept]
        view.flags.writeable = False
        return view
