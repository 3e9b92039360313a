"""RANSAC alignment: recovers known transforms through 60% wrong matches, and refuses degenerate input."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from drone_agent.mapping.alignment import Model, spread_batch
from drone_agent.mapping.params import MappingParams
from drone_agent.mapping.ransac import (
    DEGENERATE,
    NOT_SIGNIFICANT,
    TOO_FEW_CANDIDATES,
    _chance_of_inlier,
    _distinct_count,
    _pairwise_distances,
    _verified_pairs,
    false_alarms,
    robust_align,
    squared_bound,
    yaw_sigma_deg,
)
from drone_agent.mapping.synthetic import random_pose
from drone_agent.mapping.transform import RigidTransform
from tools.bench_mapping import baseline_false_alarms

WRONG_SHARE = 0.6


def correspondences(rng: np.random.Generator, truth: RigidTransform, count: int = 50,
                    noise_m: float = 0.0, relief_m: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`count` matches of which 60% pair a point with an unrelated place; returns a, b, is_correct."""
    a = np.column_stack([rng.uniform(0, 300, (count, 2)), rng.uniform(-relief_m, relief_m, count)])
    b = truth.apply(a) + rng.normal(0, noise_m, (count, 3))
    wrong = rng.choice(count, size=int(WRONG_SHARE * count), replace=False)
    b[wrong] = truth.apply(np.column_stack([rng.uniform(0, 300, (wrong.size, 2)), np.zeros(wrong.size)]))
    correct = np.ones(count, dtype=bool)
    correct[wrong] = False
    return a, b, correct


def errors(found: RigidTransform, truth: RigidTransform, probe: np.ndarray) -> tuple[float, float]:
    """Rotation error (degrees) and the worst displacement (m) of the probe points."""
    angle = math.degrees(found.rotation_angle_to(truth))
    return angle, float(np.max(np.linalg.norm(found.apply(probe) - truth.apply(probe), axis=1)))


@pytest.mark.parametrize("seed", range(5))
def test_yaw4_recovers_within_half_degree_and_20cm_through_60_percent_wrong(seed: int) -> None:
    rng = np.random.default_rng(seed)
    truth = random_pose(rng, 300.0)
    a, b, correct = correspondences(rng, truth)
    result = robust_align(a, b, MappingParams(), np.random.default_rng(100 + seed))
    assert result.accepted and result.transform is not None
    angle, offset = errors(result.transform, truth, a)
    assert angle <= 0.5 and offset <= 0.2
    assert np.array_equal(result.inlier_mask, correct)
    assert result.inliers == int(correct.sum()) and result.candidates == a.shape[0]


@pytest.mark.parametrize("seed", range(5))
def test_rigid6_recovers_full_rotation_through_60_percent_wrong(seed: int) -> None:
    rng = np.random.default_rng(50 + seed)
    truth = random_pose(rng, 300.0, full_rotation=True)
    a, b, correct = correspondences(rng, truth, relief_m=20.0)
    params = MappingParams(model=Model.RIGID6, iterations=512)
    result = robust_align(a, b, params, np.random.default_rng(seed))
    assert result.accepted and result.transform is not None
    angle, offset = errors(result.transform, truth, a)
    assert angle <= 0.5 and offset <= 0.2
    assert result.inliers == int(correct.sum())


def test_degradation_with_position_noise_is_graceful() -> None:
    """Prints yaw/translation error against noise; each level stays accepted and its error bounded."""
    rows = []
    for noise in (0.0, 0.25, 0.5, 1.0):
        yaw_errors, offsets, inliers = [], [], []
        for seed in range(10):
            rng = np.random.default_rng(1000 + seed)
            truth = random_pose(rng, 300.0)
            a, b, _ = correspondences(rng, truth, noise_m=noise)
            result = robust_align(a, b, MappingParams(), np.random.default_rng(seed))
            assert result.accepted and result.transform is not None
            angle, _ = errors(result.transform, truth, a)
            yaw_errors.append(angle)
            offsets.append(float(np.linalg.norm(result.transform.translation - truth.translation)))
            inliers.append(result.inliers)
        rows.append((noise, max(yaw_errors), float(np.median(offsets)), float(np.mean(inliers))))
    print("\nnoise_m  worst_yaw_deg  median_translation_m  mean_inliers (of 20 correct, 30 wrong)")
    for noise, yaw, offset, support in rows:
        print(f"{noise:7.2f}  {yaw:13.3f}  {offset:20.3f}  {support:12.1f}")
    for noise, yaw, offset, _ in rows:
        assert yaw <= 0.5 + 1.5 * noise and offset <= 0.2 + 3.0 * noise


def test_same_seed_same_result_and_candidates_reported() -> None:
    rng = np.random.default_rng(9)
    truth = random_pose(rng, 100.0)
    a, b, _ = correspondences(rng, truth, noise_m=0.3)
    first = robust_align(a, b, MappingParams(), np.random.default_rng(77))
    second = robust_align(a, b, MappingParams(), np.random.default_rng(77))
    assert first.transform is not None and second.transform is not None
    assert np.array_equal(first.transform.rotation, second.transform.rotation)
    assert np.array_equal(first.inlier_mask, second.inlier_mask)
    assert 0 < first.rms_m < MappingParams().inlier_threshold_m


def test_too_few_correspondences_give_no_transform() -> None:
    rng = np.random.default_rng(10)
    truth = random_pose(rng, 100.0)
    a = rng.uniform(0, 100, (3, 3))
    result = robust_align(a, truth.apply(a), MappingParams(), rng)
    assert not result.accepted and result.transform is None and result.reason == TOO_FEW_CANDIDATES
    empty = robust_align(np.zeros((0, 3)), np.zeros((0, 3)), MappingParams(), rng)
    assert not empty.accepted and empty.candidates == 0


@pytest.mark.parametrize("model", [Model.YAW4, Model.RIGID6])
def test_all_one_point_gives_no_transform(model: Model) -> None:
    a = np.tile([[10.0, 20.0, 0.0]], (12, 1))
    b = np.tile([[-3.0, 7.0, 0.0]], (12, 1))
    result = robust_align(a, b, MappingParams(model=model), np.random.default_rng(1))
    assert not result.accepted and result.transform is None and result.reason == DEGENERATE


def test_collinear_points_give_no_6dof_transform() -> None:
    rng = np.random.default_rng(11)
    truth = random_pose(rng, 100.0, full_rotation=True)
    a = np.linspace(0, 100, 15)[:, None] * np.array([[0.6, 0.8, 0.0]])
    result = robust_align(a, truth.apply(a), MappingParams(model=Model.RIGID6), rng)
    assert not result.accepted and result.transform is None and result.reason == DEGENERATE


def test_points_clustered_within_the_spread_floor_give_no_transform() -> None:
    rng = np.random.default_rng(12)
    truth = random_pose(rng, 100.0)
    a = np.array([50.0, 50.0, 0.0]) + rng.uniform(-0.3, 0.3, (10, 3)) * np.array([1, 1, 0])
    result = robust_align(a, truth.apply(a), MappingParams(min_spread_m=1.0), rng)
    assert not result.accepted and result.reason == DEGENERATE


def test_unrelated_matches_are_not_accepted() -> None:
    for seed in range(10):
        rng = np.random.default_rng(200 + seed)
        a = np.column_stack([rng.uniform(0, 300, (40, 2)), np.zeros(40)])
        b = np.column_stack([rng.uniform(0, 300, (40, 2)), np.zeros(40)])
        result = robust_align(a, b, MappingParams(), rng)
        assert not result.accepted and result.transform is None


def test_malformed_arrays_are_our_misuse() -> None:
    with pytest.raises(ValueError):
        robust_align(np.zeros((5, 2)), np.zeros((5, 2)), MappingParams(), np.random.default_rng(0))
    with pytest.raises(ValueError):
        robust_align(np.zeros((5, 3)), np.zeros((4, 3)), MappingParams(), np.random.default_rng(0))


def test_false_alarms_fall_with_support_and_rise_with_candidates() -> None:
    assert false_alarms(50, 20, 2, 0.001) < 1e-20
    assert false_alarms(50, 6, 2, 0.001) < false_alarms(50, 5, 2, 0.001) < false_alarms(500, 5, 2, 0.001)
    assert false_alarms(50, 2, 2, 0.001) == math.comb(50, 2)


def test_a_few_agreeing_matches_lost_among_hundreds_are_not_significant() -> None:
    """Four true matches among 300 unrelated ones: RANSAC finds them, but chance could too."""
    rng = np.random.default_rng(13)
    truth = random_pose(rng, 100.0)
    a = np.column_stack([rng.uniform(0, 300, (304, 2)), np.zeros(304)])
    b = np.column_stack([rng.uniform(0, 300, (304, 2)), np.zeros(304)])
    b[:4] = truth.apply(a[:4])
    strict = robust_align(a, b, MappingParams(inlier_threshold_m=10.0, iterations=2000), np.random.default_rng(1))
    assert not strict.accepted and strict.reason == NOT_SIGNIFICANT and strict.false_alarms > 1.0
    loose = MappingParams(inlier_threshold_m=10.0, iterations=2000, max_false_alarms=math.inf)
    assert robust_align(a, b, loose, np.random.default_rng(1)).inliers >= 4


def test_a_few_true_matches_among_many_wrong_are_found_by_distance_consistency() -> None:
    """5% true matches: random 2-point samples would almost never draw two; consistent pairs do."""
    rng = np.random.default_rng(21)
    truth = random_pose(rng, 300.0)
    a = np.column_stack([rng.uniform(0, 400, (300, 2)), np.zeros(300)])
    b = np.column_stack([rng.uniform(-200, 200, (300, 2)), np.zeros(300)])
    b[:15] = truth.apply(a[:15])
    result = robust_align(a, b, MappingParams(), np.random.default_rng(0))
    assert result.accepted and result.inliers >= 15 and np.all(result.inlier_mask[:15])
    angle, shift = errors(result.transform, truth, a[:15])  # type: ignore[arg-type]
    assert angle < 0.5 and shift < 0.2


def flight_lines(rng: np.random.Generator, count: int, strips: int, spacing: float) -> np.ndarray:
    """Points bunched along parallel flight lines, as one drone's landmarks are."""
    line = rng.integers(0, strips, count)
    return np.column_stack([rng.uniform(0, 220, count), line * spacing + rng.normal(0, 1, count), np.zeros(count)])


def test_unrelated_matches_along_flight_lines_are_not_accepted() -> None:
    """Lines on both sides line up by chance far more often than uniform points would: with chance
    taken as the inlier disc over the box, all 8 of these were accepted (measured)."""
    for seed in range(8):
        rng = np.random.default_rng(300 + seed)
        a, b = flight_lines(rng, 400, 2, 150.0), flight_lines(rng, 400, 2, 150.0)
        result = robust_align(a, b, MappingParams(), np.random.default_rng(seed))
        assert not result.accepted, (seed, result.inliers, result.false_alarms)


def test_matches_bunched_in_a_corner_pin_no_heading_and_are_refused() -> None:
    """Significant and right at the corner, but half a metre of noise over 5 m of spread is degrees of yaw."""
    rng = np.random.default_rng(31)
    truth = random_pose(rng, 300.0)
    corner = np.column_stack([rng.uniform(0, 12, (12, 2)), np.zeros(12)])
    spread = np.column_stack([rng.uniform(0, 200, (12, 2)), np.zeros(12)])
    params = MappingParams(max_yaw_sigma_deg=1.0, inlier_threshold_m=1.5)
    for a, accepted in ((corner, False), (spread, True)):
        b = truth.apply(a) + np.column_stack([rng.normal(0, 0.4, (12, 2)), np.zeros(12)])
        result = robust_align(a, b, params, np.random.default_rng(0))
        assert result.accepted is accepted
        assert result.reason == ("accepted" if accepted else "ill_conditioned")


def test_a_loose_heading_within_the_weak_bound_is_accepted_as_weak() -> None:
    """The same corner as above: refused at 1 deg, accepted as weak when the weak bound covers its
    yaw sigma, and refused again when the weak bound is below it."""
    rng = np.random.default_rng(31)
    truth = random_pose(rng, 300.0)
    a = np.column_stack([rng.uniform(0, 12, (12, 2)), np.zeros(12)])
    b = truth.apply(a) + np.column_stack([rng.normal(0, 0.4, (12, 2)), np.zeros(12)])
    strict = MappingParams(max_yaw_sigma_deg=1.0, inlier_threshold_m=1.5)
    found = robust_align(a, b, strict, np.random.default_rng(0))
    sigma = yaw_sigma_deg(found.rms_m, float(spread_batch(Model.YAW4, b[found.inlier_mask][None])[0]), found.inliers)
    assert found.reason == "ill_conditioned" and sigma > 1.0
    for weak, reason in ((sigma * 1.01, "weak"), (sigma * 0.99, "ill_conditioned")):
        result = robust_align(a, b, replace(strict, weak_yaw_sigma_deg=weak), np.random.default_rng(0))
        assert result.reason == reason and result.accepted is (reason == "weak")
        assert (result.transform is not None) is result.accepted


def test_false_alarms_from_the_table_equal_the_term_by_term_sum_exactly() -> None:
    for candidates in (4, 50, 121, 255, 256, 257, 900, 3000):
        for inliers in sorted({min(k, candidates) for k in (2, 3, 4, 7, candidates // 3, candidates)}):
            for chance in (1e-6, 0.003, 0.05, 0.4, 0.999):
                for sample in (2, 3):
                    expected = baseline_false_alarms(candidates, inliers, sample, chance)  # as first written
                    assert false_alarms(candidates, inliers, sample, chance) == expected


@pytest.mark.parametrize("threshold", [8.0, 0.1, 1.5, 3.3, 10.0, 1e-3, 7.123456789])
def test_squared_bound_splits_squares_exactly_where_their_roots_reach_the_threshold(threshold: float) -> None:
    bound = squared_bound(threshold)
    assert math.sqrt(bound) >= threshold > math.sqrt(math.nextafter(bound, 0.0))
    near = threshold ** 2 * (1.0 + np.linspace(-1e-14, 1e-14, 2001))
    assert np.array_equal(np.sqrt(near) < threshold, near < bound)


def test_pairwise_distances_are_the_float32_points_distances_to_float32_rounding() -> None:
    rng = np.random.default_rng(40)
    for scale, count in ((1.0, 150), (300.0, 600), (5e4, 150), (1e7, 300)):  # 600, 300: several row blocks
        points = rng.normal(size=(count, 3)) * scale
        north, east = (points[:, axis].astype(np.float32).astype(np.float64) for axis in (0, 1))
        exact = np.hypot(np.subtract.outer(north, north), np.subtract.outer(east, east))
        found = _pairwise_distances(points)
        assert found.dtype == np.float32 and found.shape == (count, count)
        assert np.array_equal(found, found.T) and not np.diagonal(found).any()
        assert np.all(np.abs(found - exact) <= 4 * np.finfo(np.float32).eps * exact)


@pytest.mark.parametrize("count", [120, 300])  # ranks in 16 bits, and not
def test_verified_pairs_come_best_connected_first_in_index_order_within_ties(count: int) -> None:
    rng = np.random.default_rng(41)
    truth = random_pose(rng, 300.0)
    a, b, _ = correspondences(rng, truth, count=count, noise_m=1.0)
    params = MappingParams(iterations=150)
    found = _verified_pairs(a, b, params)
    assert found is not None and found.shape == (150, 2)
    distances_a, distances_b = _pairwise_distances(a), _pairwise_distances(b)
    consistent = ((np.minimum(distances_a, distances_b) >= 2.0 * params.min_spread_m)
                  & (np.abs(distances_a - distances_b) <= 2.0 * params.inlier_threshold_m))
    degree = consistent.sum(axis=1)
    first, second = np.nonzero(np.triu(consistent, k=1))
    low, high = np.minimum(degree[first], degree[second]), np.maximum(degree[first], degree[second])
    order = np.lexsort((second, first, -high, -low))[: params.iterations]
    assert np.array_equal(found, np.column_stack([first[order], second[order]]))


def test_chance_of_inlier_counts_close_distinct_pairs_as_their_roots_do() -> None:
    rng = np.random.default_rng(42)
    points = flight_lines(rng, 200, 3, 20.0)
    points[:30] = points[30:60]  # landmarks matched twice count once
    distinct = np.unique(points[:, :2], axis=0)
    gaps = np.sqrt(np.sum((distinct[:, None, :] - distinct[None, :, :]) ** 2, axis=-1))
    for threshold in (2.0, 8.0, 25.0):
        close = (np.count_nonzero(gaps < threshold) - len(distinct)) / (len(distinct) * (len(distinct) - 1))
        extent = np.ptp(points[:, :2], axis=0)
        uniform = min(1.0, math.pi * threshold ** 2 / max(float(extent[0] * extent[1]), math.pi * threshold ** 2))
        assert _chance_of_inlier(points, threshold) == max(uniform, close)


def test_non_finite_matches_are_our_misuse() -> None:
    a = np.random.default_rng(43).uniform(0, 100, (10, 3))
    for bad in (math.nan, math.inf):
        b = a.copy()
        b[3, 1] = bad
        with pytest.raises(ValueError, match="finite"):
            robust_align(a, b, MappingParams(), np.random.default_rng(0))


def test_distinct_count_is_bytewise_with_or_without_shared_first_coordinates() -> None:
    rng = np.random.default_rng(44)
    points = np.round(rng.normal(size=(40, 3)) * 3) / 2  # many shared first coordinates
    points[10:15] = points[0]  # one landmark matched six times
    signed = points.copy()
    signed[:, 0] = 0.0
    signed[::2, 0] = -0.0  # -0.0 and 0.0 are different bytes, as the old unique-based count had them
    for case in (points, signed, points[:0], points[:1], rng.normal(size=(30, 3))):
        rows = {row.tobytes() for row in np.ascontiguousarray(case)}
        assert _distinct_count(case) == len(rows)
