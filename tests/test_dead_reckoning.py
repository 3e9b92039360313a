"""Dead reckoning against analytic kinematics, the paper's step-4 error, and the SITL log's drift."""
from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drone_agent.navigation.autopilot import AutopilotEstimator
from drone_agent.navigation.dead_reckoning import GRAVITY_NED, DeadReckoning, integrate_step
from drone_agent.navigation.rotation import body_to_ned
from drone_agent.navigation.geodesy import north_east
from drone_agent.navigation.simstate import simstate_latlon
from drone_agent.runtime.mavlink_source import iter_messages, mavutil

MAV = mavutil.mavlink
RATE_HZ = 100


def attitude(t: float, roll: float, pitch: float, yaw: float) -> Any:
    return MAV.MAVLink_attitude_message(round(t * 1000), roll, pitch, yaw, 0.0, 0.0, 0.0)


def highres(t: float, accel_frd: np.ndarray) -> Any:
    x, y, z = (float(v) for v in accel_frd)
    return MAV.MAVLink_highres_imu_message(round(t * 1e6), x, y, z, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x1FFF)


def specific_force(accel_ned: np.ndarray, roll: float, pitch: float, yaw: float) -> np.ndarray:
    """What an ideal FRD accelerometer reads for a true NED acceleration (gravity included)."""
    force: np.ndarray = body_to_ned(roll, pitch, yaw).T @ (np.asarray(accel_ned, dtype=float) - GRAVITY_NED)
    return force


def fly(dr: DeadReckoning, accel_at: Callable[[float], np.ndarray], duration: float,
        angles: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    """Feed ATTITUDE then IMU samples at RATE_HZ for `duration` s of a true NED acceleration a(t)."""
    dr.update(attitude(0.0, *angles))
    for k in range(round(duration * RATE_HZ) + 1):
        t = k / RATE_HZ
        dr.update(highres(t, specific_force(accel_at(t), *angles)))


def test_constant_acceleration_matches_analytic_and_paper_mode_overshoots() -> None:
    a = np.array([0.8, -0.3, -0.2])
    duration, dt = 10.0, 1.0 / RATE_HZ
    correct, paper = DeadReckoning(), DeadReckoning(mode="paper")
    fly(correct, lambda t: a, duration)
    fly(paper, lambda t: a, duration)
    analytic = 0.5 * a * duration**2
    np.testing.assert_allclose(correct.position, analytic, atol=1e-6)
    np.testing.assert_allclose(correct.velocity, a * duration, atol=1e-9)
    # The paper's step 4 adds A*dt^2 per step: A*dt*T over the flight (0.1 m here, 0.2% of 40 m).
    np.testing.assert_allclose(paper.position, analytic + a * dt * duration, atol=1e-6)
    assert np.linalg.norm(paper.position - correct.position) > 0.05


def test_paper_mode_first_step_moves_one_and_a_half_a_t_squared() -> None:
    a, dt = np.array([2.0, 0.0, 0.0]), 0.5
    p_paper, _ = integrate_step(np.zeros(3), np.zeros(3), a, dt, "paper")
    p_correct, _ = integrate_step(np.zeros(3), np.zeros(3), a, dt, "correct")
    assert p_paper[0] == pytest.approx(1.5 * 2.0 * dt**2)
    assert p_correct[0] == pytest.approx(0.5 * 2.0 * dt**2)


def piecewise_truth(segments: list[tuple[float, np.ndarray]], t: float) -> tuple[np.ndarray, np.ndarray]:
    """Analytic position and velocity at t from rest under piecewise-constant acceleration."""
    p, v, start = np.zeros(3), np.zeros(3), 0.0
    for end, a in segments:
        span = min(t, end) - start
        if span <= 0:
            break
        p, v = p + v * span + 0.5 * a * span**2, v + a * span
        start = end
    return p, v


def test_piecewise_constant_acceleration_while_pitched_and_yawed() -> None:
    segments = [(3.0, np.array([1.0, 0.5, -0.4])), (6.5, np.array([-0.7, 0.2, 0.0])), (10.0, np.array([0.0, -1.2, 0.3]))]

    def accel_at(t: float) -> np.ndarray:
        return next(a for end, a in segments if t < end) if t < segments[-1][0] else segments[-1][1]

    angles = (0.1, -0.25, 2.6)
    dr = DeadReckoning()
    fly(dr, accel_at, 10.0, angles)
    p, v = piecewise_truth(segments, 10.0)
    np.testing.assert_allclose(dr.position, p, atol=1e-6)
    np.testing.assert_allclose(dr.velocity, v, atol=1e-9)
    paper = DeadReckoning(mode="paper")
    fly(paper, accel_at, 10.0, angles)
    assert np.linalg.norm(paper.position - p) > 0.01


def test_gravity_is_removed_so_a_resting_tilted_imu_stays_put() -> None:
    dr = DeadReckoning()
    fly(dr, lambda t: np.zeros(3), 5.0, (0.3, -0.2, 1.0))
    np.testing.assert_allclose(dr.position, 0.0, atol=1e-9)


def test_bad_samples_are_skipped_and_counted() -> None:
    dr = DeadReckoning()
    rest = specific_force(np.zeros(3), 0, 0, 0)
    assert dr.update(highres(0.0, rest)) is None  # before any ATTITUDE
    dr.update(attitude(0.0, 0.0, 0.0, 0.0))
    dr.update(MAV.MAVLink_attitude_message(0, math.nan, 0.0, 0.0, 0, 0, 0))
    assert dr.update(highres(0.01, rest)) is not None
    assert dr.update(highres(0.02, np.array([math.nan, 0.0, -9.8]))) is None
    assert dr.update(highres(0.03, np.array([0.0, math.inf, -9.8]))) is None
    assert dr.update(highres(0.005, rest)) is None  # time going backwards
    assert dr.update(highres(0.04, np.array([1e6, 0.0, 0.0]))) is None  # saturated / corrupt
    assert dr.update(highres(5.0, rest)) is not None  # a gap: not integrated across
    assert dict(dr.skipped) == {"no_attitude": 1, "non_finite": 3, "time_not_increasing": 1, "out_of_range": 1, "gap": 1}
    np.testing.assert_allclose(dr.position, 0.0, atol=1e-12)


def test_locks_onto_one_imu_when_two_are_streamed() -> None:
    dr = DeadReckoning()
    dr.update(attitude(0.0, 0.0, 0.0, 0.0))
    for k in range(10):
        dr.update(MAV.MAVLink_raw_imu_message(k * 10_000, 100, 0, -1000, 0, 0, 0, 0, 0, 0))
        dr.update(MAV.MAVLink_scaled_imu2_message(k * 10 + 5, 0, 0, -1000, 0, 0, 0, 0, 0, 0))
    assert dr.sensor == "RAW_IMU[0]"
    assert dr.samples_used == 10 and dr.skipped["other_sensor"] == 10
    # 100 mG forward for 0.09 s held: 0.5 * 0.980665 * 0.09^2
    assert dr.position[0] == pytest.approx(0.5 * 0.980665 * 0.09**2)


def test_raw_imu_drift_on_the_sitl_log_is_reported(mavlink_dir: Path) -> None:
    """The paper's estimator on a real stream (4 Hz RAW_IMU, milli-g steps): its drift, printed.

    Started from the autopilot's first position and velocity; drift is measured against the autopilot
    (3-D) and against SIMSTATE, the simulator's truth (horizontal only: SIMSTATE has no altitude).
    """
    messages = list(iter_messages(str(mavlink_dir / "sitl-vtol.tlog")))
    start = next(m for m in messages if m.get_type() == "LOCAL_POSITION_NED")
    dr = DeadReckoning(sensor="RAW_IMU[0]", position=(start.x, start.y, start.z), velocity=(start.vx, start.vy, start.vz))
    autopilot = AutopilotEstimator()
    reference = None
    truth_origin: tuple[float, float] | None = None
    truth = offset = None
    drift: list[tuple[float, float, float]] = []
    for msg in messages:
        if msg.get_type() == "SIMSTATE":
            latlon = simstate_latlon(msg)
            truth_origin = truth_origin or latlon
            truth = np.array(north_east(*latlon, truth_origin))
        reference = autopilot.update(msg) or reference
        pose = dr.update(msg)
        if pose is None or reference is None or reference.frame != 0 or truth is None:
            continue
        if offset is None:
            offset = pose.position[:2] - truth
        drift.append((pose.time - start.time_boot_ms / 1000,
                      float(np.linalg.norm(pose.position - reference.position)),
                      float(np.linalg.norm(pose.position[:2] - truth - offset))))
    report = {s: next((round(a), round(t)) for at, a, t in drift if at >= s) for s in (5, 10, 30, 60, 120)}
    print(f"\nRAW_IMU dead reckoning, drift in m (vs autopilot 3-D, vs SIMSTATE horizontal) after s: {report}; "
          f"samples used {dr.samples_used}, skipped {dict(dr.skipped)}")
    assert dr.samples_used > 700
    assert len(drift) > 600 and all(math.isfinite(a) and math.isfinite(t) for _, a, t in drift)


any_float = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["att", "imu", "pos"]), st.integers(0, 2**31), st.lists(any_float, min_size=6, max_size=6)), max_size=30))
def test_any_field_values_are_counted_or_used_never_raised(stream: list[tuple[str, int, list[float]]]) -> None:
    """Hostile numbers in valid messages: each estimator either uses them or counts a skip."""
    dr, autopilot = DeadReckoning(), AutopilotEstimator()
    for kind, t, v in stream:
        if kind == "att":
            msg = MAV.MAVLink_attitude_message(t, v[0], v[1], v[2], 0, 0, 0)
        elif kind == "imu":
            msg = MAV.MAVLink_highres_imu_message(t, v[0], v[1], v[2], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7)
        else:
            msg = MAV.MAVLink_local_position_ned_message(t, *v)
        for estimator in (dr, autopilot):
            pose = estimator.update(msg)
            if pose is not None:
                assert all(math.isfinite(x) for x in (pose.time, pose.north, pose.east, pose.down, pose.yaw))
    imu_messages = sum(1 for kind, _, _ in stream if kind == "imu")
    assert dr.samples_used <= imu_messages <= dr.samples_used + sum(dr.skipped.values())  # used or counted
