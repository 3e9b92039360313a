"""Ground point under a pixel against hand-computed geometry (level, pitched, yawed, misses), and from real
MAVLink bytes through PoseFeed across a heading flip."""
from __future__ import annotations

import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drone_agent.navigation.autopilot import AutopilotEstimator
from drone_agent.navigation.geolocation import CameraIntrinsics, bin_centre, capture_position, ground_point
from drone_agent.navigation.pose import Pose, PoseOutOfRange
from drone_agent.runtime.mavlink_source import iter_messages
from drone_agent.runtime.pose_feed import PoseFeed

CAMERA = CameraIntrinsics(fx=400.0, fy=400.0, cx=320.0, cy=240.0)


def at(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0, down: float = -100.0) -> Pose:
    return Pose(0.0, 10.0, 20.0, down, roll, pitch, yaw)


def test_level_centre_pixel_is_straight_below_and_capture_position_is_the_drone() -> None:
    np.testing.assert_allclose(ground_point(at(), (320, 240), CAMERA), [10, 20, 0], atol=1e-9)
    np.testing.assert_allclose(capture_position(at()), [10, 20, -100])


def test_level_offsets_follow_image_up_forward_and_right_right() -> None:
    # 80 px above centre at f=400 and 100 m: 20 m forward (north at yaw 0); 40 px right: 10 m east.
    np.testing.assert_allclose(ground_point(at(), (360, 160), CAMERA), [30, 30, 0], atol=1e-9)


def test_yawed_east_forward_becomes_east() -> None:
    np.testing.assert_allclose(ground_point(at(yaw=math.pi / 2), (320, 160), CAMERA), [10, 40, 0], atol=1e-9)
    # image right (body right) points south when facing east
    np.testing.assert_allclose(ground_point(at(yaw=math.pi / 2), (360, 240), CAMERA), [0, 20, 0], atol=1e-9)


def test_pitched_up_the_centre_ray_lands_ahead_by_h_tan_pitch() -> None:
    pitch = math.radians(20)
    expected_north = 10 + 100 * math.tan(pitch)
    np.testing.assert_allclose(ground_point(at(pitch=pitch), (320, 240), CAMERA), [expected_north, 20, 0], atol=1e-9)


def test_rolled_right_the_centre_ray_lands_left() -> None:
    roll = math.radians(15)
    np.testing.assert_allclose(ground_point(at(roll=roll), (320, 240), CAMERA), [10, 20 - 100 * math.tan(roll), 0], atol=1e-9)


def test_rays_that_miss_the_ground_give_none() -> None:
    assert ground_point(at(pitch=math.radians(100)), (320, 240), CAMERA) is None  # looking up past the horizon
    assert ground_point(at(pitch=math.radians(80)), (320, 0), CAMERA) is None  # top row above the horizon
    assert ground_point(at(down=0.0), (320, 240), CAMERA) is None  # on the ground
    assert ground_point(at(down=5.0), (320, 240), CAMERA) is None  # below it


def test_bad_inputs_raise_clearly() -> None:
    with pytest.raises(ValueError, match="focal"):
        CameraIntrinsics(0.0, 400, 320, 240)
    with pytest.raises(ValueError, match="finite"):
        CameraIntrinsics(math.nan, 400, 320, 240)
    with pytest.raises(ValueError, match="finite"):
        ground_point(at(down=math.nan), (320, 240), CAMERA)
    with pytest.raises(ValueError, match="outside"):
        bin_centre(3, 0, (3, 3), (640, 480))


def test_bin_centres_and_scaled_intrinsics() -> None:
    assert bin_centre(0, 0, (3, 3), (640, 480)) == pytest.approx((640 / 6, 80.0))
    assert bin_centre(1, 1, (3, 3), (640, 480)) == pytest.approx((320.0, 240.0))
    third = CameraIntrinsics(1220, 1220, 960, 540).scaled(1 / 3)
    assert (third.fx, third.cx, third.cy) == pytest.approx((1220 / 3, 320.0, 180.0))


# A multirotor at 85 m flies north at 8 m/s, brakes and flies back, as the simulator's lawnmower and loop
# routes do at the end of a lap: the velocity passes through zero, so its heading (along the course)
# flips by 180 deg at that instant and the braking pitch changes sign with it.
SPEED, BRAKE_S, FLIP_AT, ALTITUDE, BOOT_EPOCH = 8.0, 2.5, 10.0237, 85.0, 1_797_000_000.0


def reversal_pose(t: float) -> Pose:
    """The true pose at boot time t: p = v t - 2 v s Psi((t - t_flip) / s), Psi' = Phi, heading along v."""
    z = (t - FLIP_AT) / BRAKE_S
    pdf, cdf = math.exp(-0.5 * z * z) / math.sqrt(2 * math.pi), 0.5 * (1 + math.erf(z / math.sqrt(2)))
    north = SPEED * t - 2 * SPEED * BRAKE_S * (z * cdf + pdf)
    accel = -2 * SPEED * pdf / BRAKE_S
    yaw = 0.0 if t < FLIP_AT else math.pi
    forward_accel = accel * math.cos(yaw)
    return Pose(t, north, 0.0, -ALTITUDE, 0.0, -math.atan2(forward_accel, 9.80665), yaw)


def write_reversal_tlog(path: Path, rate_hz: float = 20.0) -> None:
    """ATTITUDE + LOCAL_POSITION_NED at rate_hz as pymavlink packs them, in .tlog records 2 ms after sending."""
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with path.open("wb") as log:
        for i in range(int(5 * rate_hz), int(15 * rate_hz)):
            t = i / rate_hz
            truth, boot_ms = reversal_pose(t), round(t * 1000)
            velocity = SPEED * (1 - math.erf((t - FLIP_AT) / BRAKE_S / math.sqrt(2)))
            record = struct.pack(">Q", round((BOOT_EPOCH + t + 0.002) * 1e6))
            for msg in (mavlink.MAVLink_attitude_message(boot_ms, truth.roll, truth.pitch, truth.yaw, 0, 0, 0),
                        mavlink.MAVLink_local_position_ned_message(boot_ms, truth.north, 0, -ALTITUDE, velocity, 0, 0)):
                log.write(record + msg.pack(sender))


def test_a_landmark_seen_while_the_heading_flips_is_refused_not_placed_far_off(tmp_path: Path) -> None:
    """Simulator run, drone d004: a frame 0.6 ms before such a flip got the attitude interpolated between the
    samples either side (yaw 14 deg for a true -52, pitch 5 for 21) and three landmarks 76-110 m off.
    Across the flip there is no pose; on either side the ground point is right."""
    write_reversal_tlog(tmp_path / "reversal.tlog")
    feed = PoseFeed(AutopilotEstimator())
    feed.feed(iter_messages(str(tmp_path / "reversal.tlog")))
    assert len(feed.history) == 200
    camera = CameraIntrinsics(fx=457.0, fy=457.0, cx=320.0, cy=240.0)  # 640x480, 70 deg across
    corner = bin_centre(0, 0, (3, 3), (640, 480))
    errors, refused = [], []
    for t in np.arange(FLIP_AT - 0.5, FLIP_AT + 0.5, 0.007):
        try:
            pose = feed.at(BOOT_EPOCH + t)
        except PoseOutOfRange as error:
            refused.append((t, str(error)))
            continue
        found, truth = ground_point(pose, corner, camera), ground_point(reversal_pose(t), corner, camera)
        assert found is not None and truth is not None
        errors.append(float(np.hypot(*(found - truth)[:2])))
    assert max(errors) < 0.5, f"a frame at the flip was placed {max(errors):.1f} m off"
    assert refused and all(10.0 < t < 10.05 and "attitude turned 180.0 deg" in why for t, why in refused)
    assert len(errors) >= 0.9 * (len(errors) + len(refused))
