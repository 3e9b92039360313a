"""RigidTransform algebra: composition, inverse and yaw agree with applying the matrices by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drone_agent.mapping.synthetic import random_pose
from drone_agent.mapping.transform import RigidTransform


def test_compose_and_inverse_match_point_application() -> None:
    rng = np.random.default_rng(1)
    first, second = random_pose(rng, 100.0, full_rotation=True), random_pose(rng, 100.0, full_rotation=True)
    points = rng.normal(size=(6, 3)) * 50
    assert np.allclose(second.compose(first).apply(points), second.apply(first.apply(points)))
    assert np.allclose(first.inverse().apply(first.apply(points)), points)
    assert math.isclose(first.rotation_angle_to(first), 0.0, abs_tol=1e-6)


def test_yaw_round_trips_and_angles_between_yaws() -> None:
    turn = RigidTransform.from_yaw(2.5, np.array([1.0, 2.0, 3.0]))
    assert math.isclose(turn.yaw, 2.5)
    other = RigidTransform.from_yaw(-2.5, np.zeros(3))
    assert math.isclose(turn.rotation_angle_to(other), 2 * math.pi - 5.0, rel_tol=1e-9)


def test_non_finite_or_misshapen_transforms_are_refused() -> None:
    with pytest.raises(ValueError):
        RigidTransform(np.eye(3), np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError):
        RigidTransform(np.eye(2), np.zeros(3))
