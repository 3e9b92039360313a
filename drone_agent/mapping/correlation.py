"""Eq. 1 between many uint8 histograms, exactly: the same bits however the rows are batched.

Correlation is computed from integer dot products (exact in float32 while every row's sum of squares
stays below 2**24, else in float64) over the bins both sides use, and per-row integer sums, so a
block cut from one big product equals the block computed alone. That keeps the global map a pure
function of the set, whether it was built at once or one landmark at a time.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FLOAT32_EXACT = float(2**24)  # integer sums below this are exact in float32


@dataclass(frozen=True)
class HistogramRows:
    """uint8 histograms (n, length) with each row's exact sum, sum of squares and centred norm."""

    histograms: np.ndarray
    sums: np.ndarray
    squares: np.ndarray
    norms: np.ndarray

    @classmethod
    def of(cls, histograms: np.ndarray) -> HistogramRows:
        hist = np.asarray(histograms)
        if hist.ndim != 2 or hist.dtype != np.uint8 or hist.shape[1] < 2:
            raise ValueError(f"expected (n, length >= 2) uint8 histograms, got {hist.dtype} {hist.shape}")
        wide = hist.astype(np.int64)
        sums = wide.sum(axis=1).astype(np.float64)
        squares = (wide * wide).sum(axis=1).astype(np.float64)
        norms = np.sqrt(np.maximum(squares - sums**2 / hist.shape[1], 0.0))
        return cls(hist, sums, squares, norms)

    def __len__(self) -> int:
        return int(self.histograms.shape[0])

    def stacked_after(self, others: list[HistogramRows]) -> HistogramRows:
        """Self followed by `others`, as one block of rows."""
        parts = [self, *others]
        return HistogramRows(np.concatenate([p.histograms for p in parts]), np.concatenate([p.sums for p in parts]),
                             np.concatenate([p.squares for p in parts]), np.concatenate([p.norms for p in parts]))

    def take(self, which: slice | np.ndarray) -> HistogramRows:
        """Some of the rows (a slice is a view, an index array a copy), with their sums as computed."""
        return HistogramRows(self.histograms[which], self.sums[which], self.squares[which], self.norms[which])


def correlations(a: HistogramRows, b: HistogramRows) -> np.ndarray:
    """Eq. 1 (Pearson) between every row of a and of b, float64 (len(a), len(b)); flat rows give 0."""
    if a.histograms.shape[1] != b.histograms.shape[1]:
        raise ValueError("histograms must have the same length")
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    smaller = a if len(a) <= len(b) else b  # zero bins add nothing: the smaller side's are enough, and cheap
    shared = np.flatnonzero(smaller.histograms.any(axis=0))
    exact32 = max(float(a.squares.max()), float(b.squares.max())) < FLOAT32_EXACT
    dtype = np.float32 if exact32 else np.float64
    dots = (a.histograms[:, shared].astype(dtype) @ b.histograms[:, shared].astype(dtype).T).astype(np.float64)
    centred = dots - np.outer(a.sums, b.sums) / a.histograms.shape[1]
    scale = np.outer(a.norms, b.norms)
    result: np.ndarray = np.divide(centred, scale, out=np.zeros_like(centred), where=scale > 0)
    return result
