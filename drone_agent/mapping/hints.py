"""Pair hints: an alignment one drone found, re-tested by every other drone on its own landmarks.

Searching a pair of origins (RANSAC over every candidate) is what costs; checking a claimed set of
matches is a refit and one pass over the candidates. So the two drones of a pair search it, publish
the inliers they found, and every agent takes the claim only if it passes the very tests a search's
winner must pass (support, spread, significance, yaw conditioning) on the candidates it holds.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drone_agent.mapping.alignment import fit_batch, residuals_batch, spread_batch
from drone_agent.mapping.params import MappingParams
from drone_agent.mapping.ransac import (
    ACCEPTED,
    DEGENERATE,
    ILL_CONDITIONED,
    NOT_SIGNIFICANT,
    TOO_FEW_INLIERS,
    AlignmentResult,
    _chance_of_inlier,
    _distinct_count,
    false_alarms,
    yaw_sigma_deg,
)
from drone_agent.mapping.transform import RigidTransform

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
    if index_a is None or index_b is None:
        return AlignmentResult(False, PENDING, len(candidates_a), 0, float("nan"), None,
                               np.zeros(len(candidates_a), dtype=bool))
    return accept_inliers(positions_a[candidates_a], positions_b[candidates_b],
                          positions_a[index_a], positions_b[index_b], params)


def _indices(sorted_seqs: np.ndarray, wanted: np.ndarray) -> np.ndarray | None:
    """Where each wanted seq sits in sorted_seqs; None if any is absent."""
    where = np.searchsorted(sorted_seqs, wanted)
    if np.any(where >= len(sorted_seqs)) or np.any(sorted_seqs[np.minimum(where, len(sorted_seqs) - 1)] != wanted):
        return None
    return where


def accept_inliers(a: np.ndarray, b: np.ndarray, seed_a: np.ndarray, seed_b: np.ndarray,
                   params: MappingParams) -> AlignmentResult:
    """Fit the seed matches, refine over the candidates (a[i] <-> b[i]) and apply robust_align's tests."""
    model, threshold = params.model, params.inlier_threshold_m
    n = a.shape[0]
    rejected = np.zeros(n, dtype=bool)
    if n < max(params.min_inliers, model.minimal_sample) or seed_a.shape[0] < model.minimal_sample:
        return AlignmentResult(False, TOO_FEW_INLIERS, n, 0, float("nan"), None, rejected)
    rotation, translation = fit_batch(model, seed_a[None], seed_b[None])
    inliers = residuals_batch(rotation, translation, a, b)[0] < threshold
    for _ in range(params.refinements + 1):
        if np.count_nonzero(inliers) < model.minimal_sample:
            return AlignmentResult(False, TOO_FEW_INLIERS, n, int(np.count_nonzero(inliers)), float("nan"),
                                   None, rejected)
        rotation, translation = fit_batch(model, a[inliers][None], b[inliers][None])
        refit = residuals_batch(rotation, translation, a, b)[0] < threshold
        if np.array_equal(refit, inliers):
            break
        inliers = refit
    distances = residuals_batch(rotation, translation, a, b)[0]
    inliers = distances < threshold
    support = min(_distinct_count(a[inliers]), _distinct_count(b[inliers]))
    rms = float(np.sqrt(np.mean(distances[inliers] ** 2))) if support else float("nan")
    alarms = false_alarms(n, support, model.minimal_sample, _chance_of_inlier(b, threshold))
    reason = ACCEPTED
    if support < params.min_inliers:
        reason = TOO_FEW_INLIERS
    elif (spread_batch(model, a[inliers][None])[0] < params.min_spread_m
          or spread_batch(model, b[inliers][None])[0] < params.min_spread_m):
        reason = DEGENERATE
    elif alarms > params.max_false_alarms:
        reason = NOT_SIGNIFICANT
    elif yaw_sigma_deg(rms, spread_batch(model, b[inliers][None])[0], support) > params.max_yaw_sigma_deg:
        reason = ILL_CONDITIONED
    if reason != ACCEPTED:
        return AlignmentResult(False, reason, n, support, rms, None, inliers, alarms)
    return AlignmentResult(True, ACCEPTED, n, support, rms, RigidTransform(rotation[0], translation[0]),
                           inliers, alarms)
