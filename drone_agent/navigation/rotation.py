"""Attitude maths: MAVLink roll/pitch/yaw (ZYX Euler, body FRD) to a body->NED rotation, angle wrapping."""
from __future__ import annotations

import math

import numpy as np


def body_to_ned(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix R (3x3) with v_ned = R @ v_body, for MAVLink's yaw-pitch-roll (ZYX) Euler angles."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """The angle (rad, in [0, pi]) of the rotation that takes attitude matrix `a` to `b`."""
    cosine = (float(np.trace(a.T @ b)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, cosine)))


def wrap_angle(angle: float) -> float:
    """The same angle in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def lerp_angle(a: float, b: float, fraction: float) -> float:
    """Interpolate from a to b along the shorter arc (so 179 deg -> -179 deg passes 180, not 0)."""
    return wrap_angle(a + fraction * wrap_angle(b - a))
