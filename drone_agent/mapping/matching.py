"""Candidate correspondences between two origins' landmarks: histogram correlation (Eq. 1), kept few."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drone_agent.perception.similarity import normalised


@dataclass(frozen=True)
class Candidates:
    """Index pairs (into the two origins' sorted landmark lists) and their correlation."""

    index_a: np.ndarray
    index_b: np.ndarray
    correlation: np.ndarray

    def __len__(self) -> int:
        return int(self.index_a.size)


def _top_k_mask(scores: np.ndarray, k: int) -> np.ndarray:
    """True where an entry is among the k highest of its row (ties broken by lower column index)."""
    if k == 1:
        mask = np.zeros(scores.shape, dtype=bool)
        mask[np.arange(scores.shape[0]), np.argmax(scores, axis=1)] = True
        return mask
    order = np.argsort(-scores, axis=1, kind="stable")[:, :k]
    mask = np.zeros(scores.shape, dtype=bool)
    np.put_along_axis(mask, order, True, axis=1)
    return mask


def match_candidates(norm_a: np.ndarray, norm_b: np.ndarray, min_correlation: float = 0.6,
                     top_k: int = 1, mutual: bool = True) -> Candidates:
    """Candidates between rows from `descriptor.normalised`; see `candidates_from_scores`."""
    if norm_a.shape[0] == 0 or norm_b.shape[0] == 0:
        return candidates_from_scores(np.zeros((norm_a.shape[0], norm_b.shape[0]), dtype=np.float32),
                                      min_correlation, top_k, mutual)
    return candidates_from_scores(norm_a @ norm_b.T, min_correlation, top_k, mutual)


def candidates_from_scores(scores: np.ndarray, min_correlation: float = 0.6, top_k: int = 1,
                           mutual: bool = True) -> Candidates:
    """Pairs with correlation >= min_correlation in each other's top-k (mutual) or in either's top-k.

    Both rules are symmetric in a and b; top_k=1 with mutual=True is mutual-best. Many candidates per
    landmark are affordable: spatial verification in RANSAC sorts the few true ones out.
    """
    if top_k < 1:
        raise ValueError(f"top_k must be >= 1, got {top_k}")
    if not -1.0 <= min_correlation <= 1.0:
        raise ValueError(f"min_correlation must lie in [-1, 1], got {min_correlation}")
    if scores.shape[0] == 0 or scores.shape[1] == 0:
        empty = np.zeros(0, dtype=np.int64)
        return Candidates(empty, empty.copy(), np.zeros(0, dtype=np.float32))
    rows = _top_k_mask(scores, min(top_k, scores.shape[1]))
    columns = _top_k_mask(scores.T, min(top_k, scores.shape[0])).T
    keep = (scores >= min_correlation) & ((rows & columns) if mutual else (rows | columns))
    index_a, index_b = np.nonzero(keep)
    return Candidates(index_a.astype(np.int64), index_b.astype(np.int64), scores[index_a, index_b])


class HeldDescriptors:
    """Many held histograms, kept normalised and bin-major, to correlate one newcomer with all at once.

    Held rows are zero-mean, so Eq. 1 against a query q is (q · h) / |q - mean(q)|: only q's non-zero
    bins are read, and real ground histograms use about one bin in eight.
    """

    def __init__(self, length: int = 512, capacity: int = 1024) -> None:
        if length < 2 or capacity < 1:
            raise ValueError(f"length must be >= 2 and capacity >= 1, got {length}, {capacity}")
        self.length = length
        self._columns = np.zeros((length, capacity), dtype=np.float32)
        self.count = 0

    def add(self, histograms: np.ndarray) -> None:
        """Hold more histograms (rows of shape (n, length))."""
        rows = normalised(_checked(histograms, self.length))
        needed = self.count + rows.shape[0]
        if needed > self._columns.shape[1]:
            grown = np.zeros((self.length, max(needed, 2 * self._columns.shape[1])), dtype=np.float32)
            grown[:, : self.count] = self._columns[:, : self.count]
            self._columns = grown
        self._columns[:, self.count : needed] = rows.T
        self.count = needed

    def correlate(self, histogram: np.ndarray) -> np.ndarray:
        """Eq. 1 between one histogram and every held one, in the order they were added: shape (count,)."""
        query = _checked(histogram, self.length)[0].astype(np.float32)
        norm = float(np.linalg.norm(query - query.mean()))
        if norm == 0.0:
            return np.zeros(self.count, dtype=np.float32)
        bins = np.flatnonzero(query)
        return np.asarray((query[bins] / norm) @ self._columns[bins, : self.count])

    def matches(self, histogram: np.ndarray, min_correlation: float = 0.6) -> np.ndarray:
        """Indices of held histograms whose correlation with `histogram` reaches min_correlation."""
        return np.flatnonzero(self.correlate(histogram) >= min_correlation)


def _checked(histograms: np.ndarray, length: int) -> np.ndarray:
    rows = np.atleast_2d(np.asarray(histograms))
    if rows.ndim != 2 or rows.shape[1] != length or not np.all(np.isfinite(rows)) or np.any(rows < 0):
        raise ValueError(f"expected non-negative finite histograms of length {length}, got shape {rows.shape}")
    return rows
