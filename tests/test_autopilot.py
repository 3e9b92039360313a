"""The autopilot estimator against the SITL simulator's truth, frame resets, and bad fields."""
from __future__ import annotations

import math
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from drone_agent.navigation.autopilot import AutopilotEstimator
from drone_agent.navigation.geodesy import north_east
from drone_agent.navigation.geolocation import CameraIntrinsics, ground_point
from drone_agent.navigation.pose import PoseHistory
from drone_agent.navigation.simstate import simstate_latlon
from drone_agent.runtime.mavlink_source import iter_messages, mavutil

MAV = mavutil.mavlink


def horizontal_errors(log: Path) -> tuple[np.ndarray, AutopilotEstimator, list[float]]:
    """Per pose of the first local frame: distance to SIMSTATE's true position, in metres.

    SIMSTATE is lat/lng (degE7) without a time field, so each pose is paired with the latest SIMSTATE
    in the stream; the unknown local origin is fixed by the first pair (one offset, not a fit).
    """
    estimator = AutopilotEstimator()
    truth: tuple[float, float] | None = None
    pairs: list[tuple[float, float, float, float]] = []
    frame_starts: list[float] = []
    for msg in iter_messages(str(log)):
        if msg.get_type() == "SIMSTATE":
            truth = simstate_latlon(msg)
        pose = estimator.update(msg)
        if pose is None or truth is None:
            continue
        if pose.frame != len(frame_starts):
            frame_starts.append(pose.time)
        if pose.frame == 0:
            pairs.append((pose.north, pose.east, *truth))
    origin = pairs[0][2:]
    true_ne = np.array([north_east(lat, lon, origin) for _, _, lat, lon in pairs])
    estimated = np.array([(n, e) for n, e, _, _ in pairs])
    offset = estimated[0] - true_ne[0]
    return np.linalg.norm(estimated - true_ne - offset, axis=1), estimator, frame_starts


def test_autopilot_estimate_tracks_simstate_truth(mavlink_dir: Path) -> None:
    errors, estimator, frame_starts = horizontal_errors(mavlink_dir / "sitl-vtol.tlog")
    median, p95, worst = np.median(errors), np.percentile(errors, 95), errors.max()
    print(f"\nLOCAL_POSITION_NED vs SIMSTATE over {len(errors)} poses: median {median:.2f} m, "
          f"p95 {p95:.2f} m, max {worst:.2f} m; skipped {dict(estimator.skipped)}")
    # Measured: median 1.36, p95 4.55, max 22.3 m. The max is the pose at boot 707.477 s, after a
    # telemetry gap: the latest SIMSTATE in the stream is then 0.9 s older (22 m at ~25 m/s), a
    # pairing artefact, not estimator error. The bounds leave ~50% headroom over what was measured.
    assert len(errors) > 600  # frame 0 lasts 177 s of a ~4 Hz stream: 679 poses
    assert median < 2.0
    assert p95 < 7.0
    assert worst < 35.0


def test_origin_reset_on_landing_starts_a_new_frame(mavlink_dir: Path) -> None:
    """ArduPilot resets home and the local origin at 'Land complete' (boot time 785.5 s): one new frame."""
    _, estimator, frame_starts = horizontal_errors(mavlink_dir / "sitl-vtol.tlog")
    assert estimator.frame == 1
    assert 785.0 < frame_starts[0] < 786.0


def test_needs_attitude_and_finite_fields() -> None:
    est = AutopilotEstimator()
    assert est.update(MAV.MAVLink_local_position_ned_message(1000, 1, 2, -3, 0, 0, 0)) is None
    est.update(MAV.MAVLink_attitude_message(1000, 0.1, 0.2, 0.3, 0, 0, 0))
    pose = est.update(MAV.MAVLink_local_position_ned_message(1100, 1, 2, -3, 0, 0, 0))
    assert pose is not None and (pose.north, pose.east, pose.down, pose.yaw) == (1, 2, -3, 0.3)
    assert pose.time == 1.1
    assert est.update(MAV.MAVLink_local_position_ned_message(1200, math.nan, 2, -3, 0, 0, 0)) is None
    assert est.update(MAV.MAVLink_local_position_ned_message(1200, 1, 2, -3, 0, math.inf, 0)) is None
    assert est.update(MAV.MAVLink_local_position_ned_message(1100, 1, 2, -3, 0, 0, 0)) is None
    est.update(MAV.MAVLink_attitude_message(1300, math.nan, 0.2, 0.3, 0, 0, 0))
    after = est.update(MAV.MAVLink_local_position_ned_message(1400, 1, 2, -3, 0, 0, 0))
    assert after is not None and after.roll == 0.1  # the bad ATTITUDE did not replace the good one
    assert dict(est.skipped) == {"no_attitude": 1, "non_finite": 3, "time_not_increasing": 1}
    assert est.frame == 0


def test_global_position_source_on_the_real_arduplane_log(mavlink_dir: Path) -> None:
    """A real Pixhawk log has no LOCAL_POSITION_NED: GLOBAL_POSITION_INT gives the poses instead.

    Checked against the raw GPS (GPS_RAW_INT, not truth: it lags the EKF by a fraction of a second)
    and the README's ceiling of ~105 m. Measured: 1098 poses, median 0.15 m, p95 11.9 m from the GPS,
    highest at 105.4 m; the p95 is GPS lag in turns at ~25 m/s.
    """
    local, estimator = AutopilotEstimator(), AutopilotEstimator(source="global")
    gps: tuple[float, float] | None = None
    gaps, heights = [], []
    for msg in iter_messages(str(mavlink_dir / "real-arduplane.tlog")):
        if msg.get_type() == "GPS_RAW_INT" and msg.fix_type >= 3:
            gps = (msg.lat * 1e-7, msg.lon * 1e-7)
        assert local.update(msg) is None
        pose = estimator.update(msg)
        if pose is None or gps is None or estimator.origin is None:
            continue
        north, east = north_east(*gps, estimator.origin)
        gaps.append(math.hypot(pose.north - north, pose.east - east))
        heights.append(-pose.down)
    print(f"\nreal ArduPlane, GLOBAL_POSITION_INT poses vs GPS_RAW_INT: {len(gaps)} poses, median "
          f"{np.median(gaps):.2f} m, p95 {np.percentile(gaps, 95):.2f} m; top {max(heights):.1f} m")
    assert len(gaps) > 1000 and estimator.frame == 0 and not estimator.skipped
    assert np.median(gaps) < 1.0 and np.percentile(gaps, 95) < 20.0
    assert 95.0 < max(heights) < 115.0


def test_global_source_refuses_no_fix_and_impossible_coordinates() -> None:
    est = AutopilotEstimator(source="global")
    est.update(MAV.MAVLink_attitude_message(1000, 0, 0, 0, 0, 0, 0))
    assert est.update(MAV.MAVLink_global_position_int_message(1000, 0, 0, 0, 0, 0, 0, 0, 0)) is None
    assert est.update(MAV.MAVLink_global_position_int_message(1100, 2_000_000_000, 10, 0, 0, 0, 0, 0, 0)) is None
    first = est.update(MAV.MAVLink_global_position_int_message(1200, -353_600_000, 1_491_650_000, 0, 50_000, 100, 0, -50, 0))
    later = est.update(MAV.MAVLink_global_position_int_message(1300, -353_599_910, 1_491_650_000, 0, 51_000, 100, 0, -50, 0))
    assert first is not None and (first.north, first.east, first.down) == (0.0, 0.0, -50.0)
    assert later is not None and later.north == pytest.approx(1.0, abs=0.01) and later.down == -51.0
    assert dict(est.skipped) == {"no_fix": 1, "out_of_range": 1}
    with pytest.raises(ValueError, match="source"):
        AutopilotEstimator(source="gps")  # type: ignore[arg-type]


def frame_time(path: Path) -> float:
    """Capture time of a real frame from its name: rawYYYYMMDDhhmmssCCZ.png, UTC, CC in 1/100 s."""
    stamp = path.stem.removeprefix("raw").removesuffix("Z")
    moment = datetime.strptime(stamp[:14], "%Y%m%d%H%M%S").replace(tzinfo=timezone.utc)
    return moment.timestamp() + int(stamp[14:]) / 100


def test_real_frames_find_their_pose_on_the_receive_clock(mavlink_dir: Path) -> None:
    """The three real nadir frames, stamped in UTC, fall inside the real log's pose history."""
    estimator, history = AutopilotEstimator(source="global", clock="receive"), PoseHistory(capacity=4096)
    for msg in iter_messages(str(mavlink_dir / "real-arduplane.tlog")):
        if (pose := estimator.update(msg)) is not None:
            history.add(pose)
    frames = sorted(mavlink_dir.glob("raw*Z.png"))
    assert len(frames) == 3 and history.rejected == 0
    poses = [history.at(frame_time(frame)) for frame in frames]
    width, height = 1280, 960
    camera = CameraIntrinsics(fx=1000.0, fy=1000.0, cx=width / 2, cy=height / 2)  # only the centre is used
    for frame, pose in zip(frames, poses):
        centre = ground_point(pose, (width / 2, height / 2), camera)
        print(f"\n{frame.name}: pose N {pose.north:.1f} E {pose.east:.1f} alt {-pose.down:.1f} m, "
              f"roll {math.degrees(pose.roll):.1f} pitch {math.degrees(pose.pitch):.1f} deg; centre on ground {centre}")
        assert centre is not None and 5.0 < -pose.down < 110.0  # airborne (a low pass over the runway)
        # The optical axis is body down: it meets the ground h*tan(tilt) from the point below the drone.
        tilt = math.acos(math.cos(pose.roll) * math.cos(pose.pitch))
        offset = math.hypot(centre[0] - pose.north, centre[1] - pose.east)
        assert offset == pytest.approx(-pose.down * math.tan(tilt), rel=1e-9, abs=1e-9)
    assert poses[0].time < poses[1].time < poses[2].time
