"""Acceleration units per MAVLink IMU message, sensor identity, and bad fields."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drone_agent.navigation.imu import MILLI_G, STANDARD_GRAVITY, imu_sample
from drone_agent.navigation.messages import BadSample
from drone_agent.runtime.mavlink_source import mavutil

MAV = mavutil.mavlink


def test_units_per_message_type() -> None:
    highres = MAV.MAVLink_highres_imu_message(2_000_000, 0.5, -1.0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7)
    scaled = MAV.MAVLink_scaled_imu2_message(1500, 100, -200, -1000, 0, 0, 0, 0, 0, 0)
    raw = MAV.MAVLink_raw_imu_message(3_000_000, 100, -200, -1000, 0, 0, 0, 0, 0, 0, 1)
    s = imu_sample(highres)
    assert s.time == 2.0 and s.sensor == "HIGHRES_IMU[0]"
    np.testing.assert_allclose(s.accel, [0.5, -1.0, -9.8])
    s = imu_sample(scaled)
    assert s.time == 1.5 and s.sensor == "SCALED_IMU2"  # pymavlink's own `.id` (116) is not a sensor id
    np.testing.assert_allclose(s.accel, [0.980665, -1.96133, -STANDARD_GRAVITY])
    s = imu_sample(raw)
    assert s.time == 3.0 and s.sensor == "RAW_IMU[1]"
    np.testing.assert_allclose(s.accel, [0.980665, -1.96133, -STANDARD_GRAVITY])  # ArduPilot: milli-g
    np.testing.assert_allclose(imu_sample(raw, raw_imu_scale=0.01).accel, [1.0, -2.0, -10.0])
    assert MILLI_G == STANDARD_GRAVITY / 1000


@pytest.mark.parametrize("field", ["xacc", "yacc", "zacc"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_fields_are_refused_with_a_reason(field: str, value: float) -> None:
    msg = MAV.MAVLink_highres_imu_message(1, 0.0, 0.0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7)
    setattr(msg, field, value)
    with pytest.raises(BadSample) as raised:
        imu_sample(msg)
    assert raised.value.reason == "non_finite"


def test_malformed_and_foreign_messages_are_refused() -> None:
    msg = MAV.MAVLink_scaled_imu2_message(1, 0, 0, -1000, 0, 0, 0, 0, 0, 0)
    msg.zacc = "loud"
    with pytest.raises(BadSample, match="malformed"):
        imu_sample(msg)
    with pytest.raises(BadSample, match="not_imu"):
        imu_sample(MAV.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0))
