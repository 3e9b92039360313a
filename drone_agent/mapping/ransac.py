"""RANSAC around the closed-form fits: minimal samples from a seeded generator, then refits on inliers.

Every shortcut here (hypotheses counted from one matrix product, squared residuals against an exact
bound, two-match fits on columns) reproduces the straightforward computation bit for bit, so the
decisions, and hence every drone's map, do not depend on which path ran.
"""
from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from drone_agent.mapping.alignment import (
    Model,
    fit_batch,
    fit_yaw_pairs,
    inlier_counts_batch,
    spread_batch,
    squared_residuals_batch,
)
from drone_agent.mapping.params import MappingParams
from drone_agent.mapping.transform import RigidTransform

TOO_FEW_CANDIDATES = "too_few_candidates"
DEGENERATE = "degenerate"
TOO_FEW_INLIERS = "too_few_inliers"
NOT_SIGNIFICANT = "not_significant"
ILL_CONDITIONED = "ill_conditioned"
ACCEPTED = "accepted"
WEAK = "weak"  # accepted, but its heading is loose: kept where a loop corroborates it or it is a leaf's only pair

DISTANCE_BLOCK = 256  # rows of candidate distances computed at once (float32 scratch: 256 x n)


@dataclass(frozen=True)
class AlignmentResult:
    """Outcome of one robust estimate; `transform` is set only when accepted (B = R·A + T).

    `false_alarms`: how many equally supported fits chance alone would give (NaN before any fit).
    """

    accepted: bool
    reason: str
    candidates: int
    inliers: int
    rms_m: float
    transform: RigidTransform | None
    inlier_mask: np.ndarray
    false_alarms: float = math.nan


def _rejected(reason: str, candidates: int, inliers: int = 0, rms: float = math.nan,
              alarms: float = math.nan, mask: np.ndarray | None = None) -> AlignmentResult:
    """A refusal; the best fit's inlier mask is kept when there was one, for diagnosis."""
    kept = np.zeros(candidates, dtype=bool) if mask is None else mask
    return AlignmentResult(False, reason, candidates, inliers, rms, None, kept, alarms)


@functools.lru_cache(maxsize=8)
def _log_factorials(size: int) -> np.ndarray:
    """log(k!) for k < size, each from math.lgamma: a read-only table shared by every test of that size."""
    table = np.array([math.lgamma(k + 1) for k in range(size)])
    table.setflags(write=False)
    return table


def false_alarms(candidates: int, inliers: int, sample: int, chance: float) -> float:
    """Expected number of minimal samples whose fit chance alone would give `inliers` supporters.

    Number of samples C(n, m) times the binomial tail P[Bin(n - m, chance) >= inliers - m], where
    `chance` is the probability that an unrelated match falls within the inlier threshold. The log
    terms are one array expression over a table of log-factorials; exp and the sum stay scalar, as
    numpy's SIMD exp differs from math.exp in the last bit.
    """
    trials, needed = candidates - sample, inliers - sample
    if needed <= 0 or chance >= 1.0:
        return float(math.comb(candidates, sample))
    log_p, log_q = math.log(chance), math.log1p(-chance)
    log_factorial = _log_factorials(max(256, 1 << trials.bit_length()))
    successes = np.arange(needed, min(trials, needed + 400) + 1)
    terms = (log_factorial[trials] - log_factorial[successes] - log_factorial[trials - successes]
             + successes * log_p + (trials - successes) * log_q).tolist()
    peak = max(terms)
    log_tail = peak + math.log(sum([math.exp(t - peak) for t in terms]))
    return math.comb(candidates, sample) * math.exp(log_tail)


@functools.lru_cache(maxsize=16)
def squared_bound(threshold: float) -> float:
    """The least square whose root reaches `threshold`, so d < threshold exactly when d² < it.

    Correctly rounded sqrt is monotonic, so squared residuals can be counted against this bound
    without their roots and without changing one decision.
    """
    bound = threshold * threshold
    while math.sqrt(bound) < threshold:
        bound = math.nextafter(bound, math.inf)
    while math.sqrt(math.nextafter(bound, 0.0)) >= threshold:
        bound = math.nextafter(bound, 0.0)
    return bound


def yaw_sigma_deg(rms_m: float, spread_m: float, support: int) -> float:
    """Standard error of a fitted yaw (degrees): residual RMS over the matches' spread, over sqrt(n).

    Two drones sharing only a corner of ground agree on a point, not on a heading: such a pair would
    carry a yaw error of degrees (metres at its origin) however significant its matches are.
    """
    if not (support > 0 and spread_m > 0 and math.isfinite(rms_m)):
        return math.inf
    return math.degrees(rms_m / (spread_m * math.sqrt(support)))


def _chance_of_inlier(points_b: np.ndarray, threshold: float) -> float:
    """Probability that an unrelated match lands within `threshold` of its partner by chance.

    The larger of the inlier disc over the box the matched points of b spread over, and how often two
    distinct matched points of b lie that close: landmarks bunch along flight lines, and a uniform
    model would call chance alignments along them significant.
    """
    north, east = points_b[:, 0], points_b[:, 1]
    area = float((north.max() - north.min()) * (east.max() - east.min()))
    disc = math.pi * threshold ** 2
    uniform = min(1.0, disc / max(area, disc))
    distinct = _distinct_rows(points_b[:, :2])
    count = distinct.shape[0]
    if count < 2:
        return uniform
    close_pairs = np.count_nonzero(_squared_gaps(distinct) < squared_bound(threshold)) - count
    return max(uniform, close_pairs / (count * (count - 1)))


def _squared_gaps(points: np.ndarray) -> np.ndarray:
    """Squared horizontal distances between all rows of (n, 2) points, float64: (n, n)."""
    north = np.subtract.outer(points[:, 0], points[:, 0])
    east = np.subtract.outer(points[:, 1], points[:, 1])
    north *= north
    east *= east
    north += east
    return north


def _draw_samples(n: int, size: int, iterations: int, rng: np.random.Generator) -> np.ndarray:
    """Index stacks (h, size): every combination when there are few, else `iterations` random draws."""
    if math.comb(n, size) <= iterations:
        return np.array(list(itertools.combinations(range(n), size)), dtype=np.int64)
    return np.argsort(rng.random((iterations, n)), axis=1)[:, :size]


def _pairwise_distances(points: np.ndarray) -> np.ndarray:
    """Horizontal distances between all rows, float32 (they only feed comparisons), within a few
    float32 roundings of the exact ones. Rows go in blocks, so the scratch stays small however many
    candidates come. (Squaring in float64 to reproduce glibc's hypotf bit for bit cost 9x as much.)
    """
    north, east = points[:, 0].astype(np.float32), points[:, 1].astype(np.float32)
    distances = np.empty((north.size, north.size), dtype=np.float32)
    for start in range(0, north.size, DISTANCE_BLOCK):
        rows = slice(start, start + DISTANCE_BLOCK)
        squares = np.subtract(north[rows, None], north[None, :], out=distances[rows])
        east_squares = np.subtract.outer(east[rows], east)
        squares *= squares
        east_squares *= east_squares
        squares += east_squares
        np.sqrt(squares, out=squares)
    return distances


def _verified_pairs(a: np.ndarray, b: np.ndarray, params: MappingParams) -> np.ndarray | None:
    """Minimal 4-DoF samples whose two matches keep their horizontal distance on both sides (within
    twice the inlier threshold), the best-connected first; None when no pair spreads enough.

    Distances are invariant under yaw + translation, so a sample of two true matches always passes,
    while most pairs holding a wrong match fail: geometry does the work histograms cannot.
    """
    dist_a, dist_b = _pairwise_distances(a), _pairwise_distances(b)
    spread = np.minimum(dist_a, dist_b) >= 2.0 * params.min_spread_m
    if not np.any(spread):
        return None
    dist_a -= dist_b
    consistent = spread & (np.abs(dist_a) <= 2.0 * params.inlier_threshold_m)
    first, second = np.divmod(np.flatnonzero(consistent), a.shape[0])
    degree = np.bincount(first, minlength=a.shape[0])
    upper = first < second
    first, second = first[upper], second[upper]
    n = a.shape[0]
    low, high = np.minimum(degree[first], degree[second]), np.maximum(degree[first], degree[second])
    # pairs come in (first, second) order, which a stable sort keeps among equal ranks, as sorting on
    # all four keys would; ranks below n² fit 16 bits (radix sort, ~8x faster) up to 256 candidates
    rank = (n - 1 - low) * n + (n - 1 - high)
    order = np.argsort(rank.astype(np.uint16) if n * n <= 1 << 16 else rank, kind="stable")[: params.iterations]
    return np.column_stack([first[order], second[order]]).astype(np.int64)


def _distinct_rows(points: np.ndarray) -> np.ndarray:
    """The distinct rows of an (n, d) float array, in no particular order (bytewise: one landmark
    matched twice counts once)."""
    rows = np.ascontiguousarray(points)
    if rows.shape[0] == 0:
        return rows
    keys = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    return np.unique(keys).view(rows.dtype).reshape(-1, rows.shape[1])


def _distinct_count(points: np.ndarray) -> int:
    """How many distinct rows (bytewise); when no two first coordinates share their bits, all of them."""
    firsts = np.sort(np.ascontiguousarray(points[:, 0]).view(np.int64))
    if not np.any(firsts[1:] == firsts[:-1]):
        return int(firsts.size)
    return int(_distinct_rows(points).shape[0])


def _best_hypothesis(rotation: np.ndarray, translation: np.ndarray, a: np.ndarray, b: np.ndarray,
                     bound: float, threshold: float, yaw_only: bool) -> np.ndarray:
    """The inlier mask of the hypothesis with most inliers, ties to the least truncated cost
    sum(min(d, threshold)), then to the first: exact rows are only computed for those tied on count.
    """
    counts = inlier_counts_batch(rotation, translation, a, b, bound, yaw_only)
    tied = np.flatnonzero(counts == counts.max())
    squared = squared_residuals_batch(rotation[tied], translation[tied], a, b, yaw_only)
    if tied.size == 1:
        return np.asarray(squared[0] < bound)
    cost = np.sum(np.minimum(np.sqrt(squared), threshold), axis=1)
    return np.asarray(squared[np.argmin(cost)] < bound)


def _refined(model: Model, a: np.ndarray, b: np.ndarray, inliers: np.ndarray, bound: float, refinements: int,
             yaw_only: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refit on the inliers until they stop changing, at most `refinements` times; then the fit (R, T)
    of the inliers kept and its squared residuals (the loop's last fit when it stopped on them)."""
    for _ in range(refinements):
        rotation, translation = fit_batch(model, a[inliers][None], b[inliers][None])
        squared = squared_residuals_batch(rotation, translation, a, b, yaw_only)[0]
        refit = squared < bound
        if np.array_equal(refit, inliers) or np.count_nonzero(refit) < model.minimal_sample:
            return rotation, translation, squared
        inliers = refit
    rotation, translation = fit_batch(model, a[inliers][None], b[inliers][None])
    return rotation, translation, squared_residuals_batch(rotation, translation, a, b, yaw_only)[0]


def _hypotheses(model: Model, sample_a: np.ndarray, sample_b: np.ndarray,
                min_spread: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each minimal sample's fit (R, T) and whether both its sides spread at least `min_spread`."""
    if model is Model.YAW4:
        rotation, translation, spread_a, spread_b = fit_yaw_pairs(sample_a, sample_b)
        return rotation, translation, (spread_a >= min_spread) & (spread_b >= min_spread)
    usable = (spread_batch(model, sample_a) >= min_spread) & (spread_batch(model, sample_b) >= min_spread)
    rotation, translation = fit_batch(model, sample_a, sample_b)
    return rotation, translation, usable


def robust_align(points_a: np.ndarray, points_b: np.ndarray, params: MappingParams,
                 rng: np.random.Generator) -> AlignmentResult:
    """Estimate B = R·A + T from putative matches (rows of a and b), most of which may be wrong."""
    a = np.asarray(points_a, dtype=np.float64)
    b = np.asarray(points_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"need two (n, 3) arrays of the same shape, got {a.shape} and {b.shape}")
    n = a.shape[0]
    model, threshold = params.model, params.inlier_threshold_m
    if n < max(params.min_inliers, model.minimal_sample):
        return _rejected(TOO_FEW_CANDIDATES, n)
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("matched points must be finite")
    bound = squared_bound(threshold)
    if model is Model.YAW4:
        verified = _verified_pairs(a, b, params)
        if verified is None:
            return _rejected(DEGENERATE, n)
        if verified.shape[0] == 0:
            return _rejected(TOO_FEW_INLIERS, n)
        samples = verified
    else:
        samples = _draw_samples(n, model.minimal_sample, params.iterations, rng)
    rotation, translation, usable = _hypotheses(model, a[samples], b[samples], params.min_spread_m)
    if not np.any(usable):
        return _rejected(DEGENERATE, n)
    if not usable.all():
        rotation, translation = rotation[usable], translation[usable]
    yaw_only = model is Model.YAW4  # fit_yaw_batch's rotations are yaws by construction
    return accept_inliers(a, b, _best_hypothesis(rotation, translation, a, b, bound, threshold, yaw_only), params)


def accept_inliers(a: np.ndarray, b: np.ndarray, inliers: np.ndarray, params: MappingParams) -> AlignmentResult:
    """Refine from a first inlier mask over finite matches a[i] <-> b[i], then apply every acceptance test.

    The end of robust_align, and all a claimed alignment (a pair hint) must pass to be believed.
    """
    n = a.shape[0]
    model, threshold = params.model, params.inlier_threshold_m
    if np.count_nonzero(inliers) < model.minimal_sample:
        return _rejected(TOO_FEW_INLIERS, n, int(np.count_nonzero(inliers)))
    bound = squared_bound(threshold)
    rotation, translation, squared = _refined(model, a, b, inliers, bound, params.refinements,
                                              model is Model.YAW4)
    distances = np.sqrt(squared)
    inliers = distances < threshold
    support = min(_distinct_count(a[inliers]), _distinct_count(b[inliers]))
    rms = float(np.sqrt(np.mean(distances[inliers] ** 2))) if support else math.nan
    alarms = false_alarms(n, support, model.minimal_sample, _chance_of_inlier(b, threshold))
    if support < params.min_inliers:
        return _rejected(TOO_FEW_INLIERS, n, support, rms, alarms, inliers)
    spread_b = float(spread_batch(model, b[inliers][None])[0])
    if spread_batch(model, a[inliers][None])[0] < params.min_spread_m or spread_b < params.min_spread_m:
        return _rejected(DEGENERATE, n, support, rms, alarms, inliers)
    if alarms > params.max_false_alarms:
        return _rejected(NOT_SIGNIFICANT, n, support, rms, alarms, inliers)
    sigma = yaw_sigma_deg(rms, spread_b, support)
    weak = params.weak_yaw_sigma_deg
    if sigma > params.max_yaw_sigma_deg and (weak is None or sigma > weak):
        return _rejected(ILL_CONDITIONED, n, support, rms, alarms, inliers)
    transform = RigidTransform(rotation[0], translation[0])
    reason = ACCEPTED if sigma <= params.max_yaw_sigma_deg else WEAK
    return AlignmentResult(True, reason, n, support, rms, transform, inliers, alarms)
