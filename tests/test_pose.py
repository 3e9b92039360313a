"""PoseHistory: interpolation at capture times, shortest-arc angles, bounds and refusals."""
from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest

from drone_agent.navigation.autopilot import AutopilotEstimator
from drone_agent.navigation.pose import Pose, PoseHistory, PoseOutOfRange
from drone_agent.navigation.rotation import lerp_angle, wrap_angle
from drone_agent.runtime.mavlink_source import iter_messages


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


def test_does_not_interpolate_across_an_attitude_jump() -> None:
    """Simulator drone d004 at a lap's end: heading -52.1 -> 127.9 deg and braking pitch 20.7 -> -20.6 deg
    between two 20 Hz samples: an attitude interpolated in between never existed (yaw 66 deg off, say)."""
    history = PoseHistory()
    before = Pose(130.75, -14.2, 18.3, -84.0, 0.0, math.radians(20.7), math.radians(-52.1))
    after = Pose(130.80, -14.2, 18.3, -84.0, 0.0, math.radians(-20.6), math.radians(127.9))
    history.add(before)
    history.add(after)
    with pytest.raises(PoseOutOfRange, match=r"attitude turned 180\.0 deg between 130\.750 and 130\.800 s"):
        history.at(130.7606)
    assert history.at(130.75) == before and history.at(130.80) == after  # the samples themselves stand


def test_a_fast_smooth_turn_is_still_interpolated() -> None:
    # The SITL VTOL log's largest step at its position rate: 33 deg in 0.24 s.
    history = PoseHistory()
    history.add(Pose(1.0, 0.0, 0.0, -50.0, math.radians(10), 0.0, math.radians(-14)))
    history.add(Pose(1.24, 2.4, 0.0, -50.0, math.radians(-10), 0.0, math.radians(12)))
    assert math.degrees(history.at(1.12).yaw) == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="max_rotation_step_rad"):
        PoseHistory(max_rotation_step_rad=0.0)


@pytest.mark.parametrize(("log", "source"), [("sitl-vtol.tlog", "local"), ("real-arduplane.tlog", "global")])
def test_real_logs_are_interpolated_everywhere_but_across_resets_and_long_gaps(
    mavlink_dir: Path, log: str, source: str
) -> None:
    """The attitude bound must not cut real flights: only a 3.4 s telemetry gap (66 deg) of the SITL log."""
    estimator, history = AutopilotEstimator(source=source), PoseHistory(capacity=1 << 16)  # type: ignore[arg-type]
    times = [p.time for msg in iter_messages(str(mavlink_dir / log))
             if (p := estimator.update(msg)) is not None and history.add(p)]
    assert len(times) > 500
    for start, end in itertools.pairwise(times):
        try:
            history.at((start + end) / 2)
        except PoseOutOfRange as error:
            assert "reset" in str(error) or end - start > 1.0, error
