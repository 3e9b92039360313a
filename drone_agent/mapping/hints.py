"""Pair hints: an alignment one drone found, re-tested by every other drone on its own landmarks.

Searching a pair of origins (RANSAC over every candidate) is what costs; checking a claimed set of
matches is a refit and one pass over the candidates. So the two drones of a pair search it, publish
the inliers they found, and every agent takes the claim only if it passes the very tests a search's
winner must pass (support, spread, significance, yaw conditioning) on the candidates it holds.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drone_agent.mapping.alignment import fit_batch, squared_residuals_batch
from drone_agent.mapping.params import MappingParams
from drone_agent.mapping.ransac import TOO_FEW_CANDIDATES, AlignmentResult, accept_inliers, squared_bound

PENDING = "hint_pending"  # the hint names landmarks not held yet
NO_HINT = "no_hint"


@dataclass(frozen=True)
class PairHint:
    """`publisher` claims these (seq in a, seq in b) matches align origins a < b; `seq` orders its claims."""

    publisher: str
    seq: int
    a: str
    b: str
    matches: tuple[tuple[int, int], ...]

    @property
    def pair(self) -> tuple[str, str]:
        return (self.a, self.b)


def hint_matches(seqs_a: np.ndarray, seqs_b: np.ndarray, limit: int) -> tuple[tuple[int, int], ...]:
    """At most `limit` (seq_a, seq_b) matches to publish, spread evenly over the inliers given in order."""
    if len(seqs_a) <= limit:
        chosen = np.arange(len(seqs_a))
    else:
        chosen = np.unique(np.linspace(0, len(seqs_a) - 1, limit).round().astype(np.int64))
    return tuple((int(seqs_a[i]), int(seqs_b[i])) for i in chosen)


def verify_hint(hint: PairHint, seqs_a: np.ndarray, positions_a: np.ndarray, seqs_b: np.ndarray,
                positions_b: np.ndarray, candidates_a: np.ndarray, candidates_b: np.ndarray,
                params: MappingParams) -> AlignmentResult:
    """The hint's matches refitted, then tested over the pair's candidates (indices into a and b).

    `seqs_*` are each origin's sorted seqs and `positions_*` their local positions. Rejected as
    pending while a named landmark is missing; otherwise accepted exactly when the refit passes.
    """
    claimed = np.array(hint.matches, dtype=np.int64).reshape(-1, 2)
    index_a = _indices(seqs_a, claimed[:, 0])
    index_b = _indices(seqs_b, claimed[:, 1])
    n = len(candidates_a)
    if index_a is None or index_b is None:
        return AlignmentResult(False, PENDING, n, 0, float("nan"), None, np.zeros(n, dtype=bool))
    if n < max(params.min_inliers, params.model.minimal_sample):
        return AlignmentResult(False, TOO_FEW_CANDIDATES, n, 0, float("nan"), None, np.zeros(n, dtype=bool))
    a, b = positions_a[candidates_a], positions_b[candidates_b]
    rotation, translation = fit_batch(params.model, positions_a[index_a][None], positions_b[index_b][None])
    seeded = squared_residuals_batch(rotation, translation, a, b)[0] < squared_bound(params.inlier_threshold_m)
    return accept_inliers(a, b, seeded, params)


def _indices(sorted_seqs: np.ndarray, wanted: np.ndarray) -> np.ndarray | None:
    """Where each wanted seq sits in sorted_seqs; None if any is absent."""
    where = np.searchsorted(sorted_seqs, wanted)
    if np.any(where >= len(sorted_seqs)) or np.any(sorted_seqs[np.minimum(where, len(sorted_seqs) - 1)] != wanted):
        return None
    return where

