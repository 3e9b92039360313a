"""Ground point under a pixel against hand-computed geometry: level, pitched, yawed, and misses."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drone_agent.navigation.geolocation import CameraIntrinsics, bin_centre, capture_position, ground_point
from drone_agent.navigation.pose import Pose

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
