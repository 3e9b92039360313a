"""World-frame geometry shared by the simulator: attitude rotations and a drone's start frame."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GRAVITY_NED = np.array([0.0, 0.0, 9.80665])


def body_to_ned(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R (3x3) with v_ned = R @ v_body for MAVLink ZYX Euler angles (body FRD)."""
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


def rotation_2d(angle: float) -> np.ndarray:
    """2x2 rotation by `angle` radians (north towards east, i.e. about NED's down axis)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def wrap_angle(angle: float) -> float:
    """The same angle in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class StartFrame:
    """A drone's own start frame in the world: origin on the ground at (north, east), x axis rotated by yaw.

    Local NED points map to the world as p_world = R(yaw) @ p_local + origin (z is shared: ground at 0).
    """

    north_m: float
    east_m: float
    yaw_rad: float

    @property
    def origin(self) -> np.ndarray:
        return np.array([self.north_m, self.east_m])

    def to_local(self, world_ned: np.ndarray) -> np.ndarray:
        """World NED point(s) (..., 3) or (..., 2) into this frame."""
        pts = np.asarray(world_ned, dtype=np.float64)
        out = pts.copy()
        out[..., :2] = (pts[..., :2] - self.origin) @ rotation_2d(self.yaw_rad)
        return out

    def to_world(self, local_ned: np.ndarray) -> np.ndarray:
        """Local NED point(s) (..., 3) or (..., 2) into the world frame."""
        pts = np.asarray(local_ned, dtype=np.float64)
        out = pts.copy()
        out[..., :2] = pts[..., :2] @ rotation_2d(self.yaw_rad).T + self.origin
        return out
