"""Closed-form fits recover exact transforms, never return a reflection, and flag degenerate point sets."""
from __future__ import annotations

import numpy as np

from drone_agent.mapping.alignment import Model, fit_rigid_batch, fit_yaw_batch, spread_batch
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
