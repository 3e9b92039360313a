"""PoseHistory: interpolation at capture times, shortest-arc angles, bounds and refusals."""
from __future__ import annotations

import math

import pytest

from drone_agent.navigation.pose import Pose, PoseHistory, PoseOutOfRange
from drone_agent.navigation.rotation import lerp_angle, wrap_angle


def pose(t: float, n: float = 0.0, yaw: float = 0.0, frame: int = 0) -> Pose:
    return Pose(t, n, 2 * n, -n, 0.0, 0.0, yaw, frame)


def test_interpolates_position_linearly() -> None:
    history = PoseHistory()
    history.add(pose(1.0, 10.0))
    history.add(pose(3.0, 30.0))
    mid = history.at(1.5)
    assert (mid.time, mid.north, mid.east, mid.down) == (1.5, 15.0, 30.0, -15.0)
    assert history.at(3.0) == pose(3.0, 30.0)


def test_yaw_takes_the_short_way_across_pi() -> None:
    history = PoseHistory()
    history.add(pose(0.0, yaw=math.radians(170)))
    history.add(pose(1.0, yaw=math.radians(-170)))
    assert abs(wrap_angle(history.at(0.5).yaw - math.pi)) < 1e-12  # 180 deg, not 0
    assert math.degrees(history.at(0.25).yaw) == pytest.approx(175.0)
    assert math.degrees(lerp_angle(math.radians(-10), math.radians(10), 0.5)) == pytest.approx(0.0, abs=1e-12)


def test_says_when_time_is_outside_what_it_holds() -> None:
    history = PoseHistory()
    with pytest.raises(PoseOutOfRange, match="holds nothing"):
        history.at(0.0)
    history.add(pose(1.0))
    history.add(pose(2.0))
    with pytest.raises(PoseOutOfRange, match=r"\[1.000, 2.000\]") as raised:
        history.at(2.5)
    assert raised.value.span == (1.0, 2.0)
    with pytest.raises(PoseOutOfRange):
        history.at(0.99)


def test_is_bounded_and_refuses_poses_that_do_not_move_time_forward() -> None:
    history = PoseHistory(capacity=3)
    for t in range(5):
        assert history.add(pose(float(t), float(t)))
    assert len(history) == 3 and history.span() == (2.0, 4.0)
    assert not history.add(pose(4.0))
    assert not history.add(pose(3.5))
    assert not history.add(pose(math.nan))
    assert history.rejected == 3
    with pytest.raises(ValueError):
        PoseHistory(capacity=1)


def test_does_not_interpolate_across_a_local_frame_reset() -> None:
    history = PoseHistory()
    history.add(pose(1.0, 10.0, frame=0))
    history.add(pose(2.0, -500.0, frame=1))
    with pytest.raises(PoseOutOfRange, match="reset"):
        history.at(1.5)
    assert history.at(2.0).frame == 1
