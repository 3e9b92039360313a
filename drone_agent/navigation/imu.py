"""Body-frame acceleration (FRD specific force, m/s^2) from MAVLink IMU messages, with their units.

HIGHRES_IMU is in m/s^2 and SCALED_IMU/SCALED_IMU2/SCALED_IMU3 in milli-g, as the spec says.
RAW_IMU is "raw sensor values" in the spec, with no unit, but ArduPilot (the autopilot that sends it)
fills it with the same milli-g values as SCALED_IMU (in the SITL log both read zacc = -999 at rest),
so milli-g is the default scale; pass `raw_imu_scale` for an autopilot that sends true ADC counts.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .messages import BadSample, boot_time_s, finite_fields

STANDARD_GRAVITY = 9.80665
MILLI_G = STANDARD_GRAVITY / 1000.0
# An IMU that reads more than this is saturated or the message is corrupt (int16 milli-g tops at ~32 g).
MAX_ACCELERATION = 33.0 * STANDARD_GRAVITY

_SCALES = {"HIGHRES_IMU": 1.0, "SCALED_IMU": MILLI_G, "SCALED_IMU2": MILLI_G, "SCALED_IMU3": MILLI_G}
IMU_TYPES = frozenset(_SCALES) | {"RAW_IMU"}


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One accelerometer reading: autopilot time (s), FRD specific force (m/s^2), which sensor sent it."""

    time: float
    accel: np.ndarray
    sensor: str


def sensor_key(msg: Any) -> str:
    """A name for the physical sensor: the message type, plus its `id` field when it has one.

    Only a declared field counts: pymavlink messages also carry `id` as the message id (116 on SCALED_IMU2).
    """
    fieldnames = msg.get_fieldnames() if hasattr(msg, "get_fieldnames") else ()
    instance = getattr(msg, "id", None) if "id" in fieldnames else None
    return f"{msg.get_type()}[{instance}]" if isinstance(instance, int) else msg.get_type()


def imu_sample(msg: Any, raw_imu_scale: float = MILLI_G) -> ImuSample:
    """The acceleration in an IMU message, in m/s^2; a non-IMU message or a bad field raises BadSample."""
    kind = msg.get_type()
    if kind not in IMU_TYPES:
        raise BadSample("not_imu", kind)
    scale = raw_imu_scale if kind == "RAW_IMU" else _SCALES[kind]
    accel = np.array(finite_fields(msg, ("xacc", "yacc", "zacc"))) * scale
    if float(np.max(np.abs(accel))) > MAX_ACCELERATION:
        raise BadSample("out_of_range", f"{kind} acceleration {accel.tolist()} m/s^2")
    return ImuSample(boot_time_s(msg), accel, sensor_key(msg))
