"""Closed-form fits recover exact transforms, never return a reflection, and flag degenerate point sets;
the fast paths (two-match fits, yaw planes, counts from one matrix product) give the general paths' bits."""
from __future__ import annotations

import numpy as np
import pytest

from drone_agent.mapping.alignment import (
    Model,
    fit_rigid_batch,
    fit_yaw_batch,
    fit_yaw_pairs,
    inlier_counts_batch,
    spread_batch,
    squared_residuals_batch,
)
from drone_agent.mapping.ransac import squared_bound
from drone_agent.mapping.synthetic import random_pose


def test_yaw_fit_recovers_yaw_and_translation_exactly() -> None:
    rng = np.random.default_rng(3)
    truth = random_pose(rng, 200.0)
    a = rng.uniform(-100, 100, size=(12, 3))
    rotation, translation = fit_yaw_batch(a[None], truth.apply(a)[None])
    assert np.allclose(rotation[0], truth.rotation, atol=1e-12)
    assert np.allclose(translation[0], truth.translation, atol=1e-9)


def test_kabsch_recovers_full_rotation_exactly() -> None:
    rng = np.random.default_rng(4)
    truth = random_pose(rng, 200.0, full_rotation=True)
    a = rng.uniform(-100, 100, size=(5, 3))
    rotation, translation = fit_rigid_batch(a[None], truth.apply(a)[None])
    assert np.allclose(rotation[0], truth.rotation, atol=1e-10)
    assert np.allclose(translation[0], truth.translation, atol=1e-8)


def test_kabsch_never_returns_a_reflection() -> None:
    rng = np.random.default_rng(5)
    a = rng.uniform(-50, 50, size=(8, 3))
    mirrored = a * np.array([1.0, -1.0, 1.0])
    rotation, _ = fit_rigid_batch(a[None], mirrored[None])
    assert np.isclose(np.linalg.det(rotation[0]), 1.0)
    assert np.allclose(rotation[0] @ rotation[0].T, np.eye(3), atol=1e-10)


def test_batched_fit_equals_one_by_one() -> None:
    rng = np.random.default_rng(6)
    a = rng.normal(size=(7, 3, 3)) * 30
    b = rng.normal(size=(7, 3, 3)) * 30
    rotation, translation = fit_rigid_batch(a, b)
    for k in range(7):
        single_r, single_t = fit_rigid_batch(a[k:k + 1], b[k:k + 1])
        assert np.allclose(rotation[k], single_r[0]) and np.allclose(translation[k], single_t[0])


def test_spread_is_zero_for_one_point_and_for_a_line_under_6dof() -> None:
    one_point = np.tile([[4.0, 5.0, 0.0]], (6, 1))[None]
    line = (np.linspace(0, 50, 6)[:, None] * np.array([1.0, 2.0, 0.5]))[None]
    spread_triangle = np.array([[[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]]])
    assert spread_batch(Model.YAW4, one_point)[0] == 0.0
    assert spread_batch(Model.RIGID6, one_point)[0] == 0.0
    assert spread_batch(Model.RIGID6, line)[0] < 1e-9
    assert spread_batch(Model.YAW4, line)[0] > 10.0
    assert spread_batch(Model.RIGID6, spread_triangle)[0] > 2.0


def yaw_stack(rng: np.random.Generator, count: int, reach: float = 300.0) -> tuple[np.ndarray, np.ndarray]:
    """`count` random yaws (as fit_yaw_batch builds them) and translations."""
    rotation, translation = fit_yaw_batch(rng.normal(size=(count, 2, 3)) * reach, rng.normal(size=(count, 2, 3)) * reach)
    return rotation, translation


def test_two_match_fits_and_spreads_equal_the_general_ones_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    a = rng.normal(size=(300, 2, 3)) * 400
    b = rng.normal(size=(300, 2, 3)) * 400
    a[:20, 1] = a[:20, 0]  # one point twice: no spread, yaw undefined
    rotation, translation, spread_a, spread_b = fit_yaw_pairs(a, b)
    expected_rotation, expected_translation = fit_yaw_batch(a, b)
    assert np.array_equal(rotation, expected_rotation) and np.array_equal(translation, expected_translation)
    assert np.array_equal(spread_a, spread_batch(Model.YAW4, a)) and np.array_equal(spread_b, spread_batch(Model.YAW4, b))
    assert np.all(spread_a[:20] == 0.0)


def test_yaw_planes_skip_no_bit_of_the_general_computation() -> None:
    rng = np.random.default_rng(8)
    rotation, translation = yaw_stack(rng, 40)
    a, b = rng.normal(size=(70, 3)) * 500, rng.normal(size=(70, 3)) * 500
    tilted = random_pose(rng, 10.0, full_rotation=True)
    general_rotation = np.concatenate([rotation, tilted.rotation[None]])
    general = squared_residuals_batch(general_rotation, np.concatenate([translation, translation[:1]]), a, b)
    assert np.array_equal(squared_residuals_batch(rotation, translation, a, b), general[:40])
    assert np.array_equal(squared_residuals_batch(rotation, translation, a, b, yaw_only=False), general[:40])
    direct = np.linalg.norm(a @ tilted.rotation.T + translation[0] - b, axis=1)
    assert np.allclose(np.sqrt(general[40]), direct, rtol=1e-12)


@pytest.mark.parametrize("offset", [0.0, 4.0e3, 3.0e6])
@pytest.mark.parametrize("hypotheses", [3, 400])
def test_inlier_counts_equal_the_planes_even_for_residuals_on_the_threshold(offset: float, hypotheses: int) -> None:
    """Half the matches sit exactly one threshold off a quarter-turn hypothesis (integer coordinates, so
    the planes give exactly the bound or its neighbours), the rest anywhere: the counts from the matrix
    product must be those of the planes, entry for entry."""
    rng = np.random.default_rng(9 + hypotheses)
    threshold = 8.0
    bound = squared_bound(threshold)
    rotation, translation = yaw_stack(rng, hypotheses)
    quarter_turns = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0)]
    for k, (c, s) in enumerate(quarter_turns):
        rotation[k, :2, :2] = [[c, -s], [s, c]]
    translation = np.rint(translation) + offset
    a = np.rint(rng.uniform(-300, 300, (120, 3))) + offset
    owner = rng.integers(0, len(quarter_turns), 120)
    steps = np.array([[threshold, 0, 0], [0, -threshold, 0], [np.nextafter(threshold, 0), 0, 0],
                      [np.nextafter(threshold, 20), 0, 0], [0.6 * threshold, 0.8 * threshold, 0]])
    b = np.einsum("kij,kj->ki", rotation[owner], a) + translation[owner] + steps[rng.integers(0, 5, 120)]
    b[60:] = rng.uniform(-300, 300, (60, 3)) + offset
    planes = squared_residuals_batch(rotation, translation, a, b)
    assert np.count_nonzero(np.abs(planes - bound) <= 1e-12 * bound) >= 40  # the hard cases are there
    expected = np.count_nonzero(planes < bound, axis=1)
    assert np.array_equal(inlier_counts_batch(rotation, translation, a, b, bound), expected)
    tilted = np.concatenate([rotation, random_pose(rng, 1.0, full_rotation=True).rotation[None]])
    moved = np.concatenate([translation, translation[:1]])
    assert np.array_equal(inlier_counts_batch(tilted, moved, a, b, bound),
                          np.count_nonzero(squared_residuals_batch(tilted, moved, a, b) < bound, axis=1))
