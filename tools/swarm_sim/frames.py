"""A drone's start frame in the simulated world, and 2-D rotations (attitudes: drone_agent.navigation.rotation)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def rotation_2d(angle: float) -> np.ndarray:
    """2x2 rotation by `angle` radians (north towards east, i.e. about NED's down axis)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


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
