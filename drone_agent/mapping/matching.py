"""Candidate correspondences between two origins' landmarks: histogram correlation (Eq. 1), kept few."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    """Pairs with correlation >= min_correlation that are in each other's top-k (mutual) or in a's top-k.

    `norm_a`, `norm_b` are rows from `descriptor.normalised`; top_k=1 with mutual=True is mutual-best.
    """
    if top_k < 1:
        raise ValueError(f"top_k must be >= 1, got {top_k}")
    if not -1.0 <= min_correlation <= 1.0:
        raise ValueError(f"min_correlation must lie in [-1, 1], got {min_correlation}")
    if norm_a.shape[0] == 0 or norm_b.shape[0] == 0:
        empty = np.zeros(0, dtype=np.int64)
        return Candidates(empty, empty.copy(), np.zeros(0, dtype=np.float32))
    scores = norm_a @ norm_b.T
    keep = scores >= min_correlation
    keep &= _top_k_mask(scores, min(top_k, scores.shape[1]))
    if mutual:
        keep &= _top_k_mask(scores.T, min(top_k, scores.shape[0])).T
    index_a, index_b = np.nonzero(keep)
    return Candidates(index_a.astype(np.int64), index_b.astype(np.int64), scores[index_a, index_b])
