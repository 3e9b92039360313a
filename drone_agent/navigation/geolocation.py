"""Where a landmark is: the drone's position at capture (the paper), or the ground point under a pixel.

The ground point (the default) casts the pixel's ray through a nadir camera fixed to the body
(image up = body forward, image right = body right, optical axis = body down; docs/conventions.md)
and intersects it with flat ground at z = 0 of the local NED frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .pose import Pose
from .rotation import body_to_ned

# A ray must descend at least this much per unit length, or its ground hit is too far to trust.
MIN_RAY_DESCENT = 1e-6


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels of the frame actually processed."""

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"camera intrinsic {name} must be a finite number, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")

    def scaled(self, factor: float) -> CameraIntrinsics:
        """The intrinsics of the same camera after resizing the frame by `factor`."""
        return CameraIntrinsics(self.fx * factor, self.fy * factor, self.cx * factor, self.cy * factor)


def bin_centre(row: int, col: int, grid: tuple[int, int], size: tuple[int, int]) -> tuple[float, float]:
    """Pixel (u, v) at the centre of bin (row, col) of a `grid` (rows, cols) over a frame `size` (w, h)."""
    rows, cols = grid
    width, height = size
    if not (0 <= row < rows and 0 <= col < cols):
        raise ValueError(f"bin ({row}, {col}) is outside a {rows}x{cols} grid")
    return (col + 0.5) * width / cols, (row + 0.5) * height / rows


def capture_position(pose: Pose) -> np.ndarray:
    """The paper's landmark position: where the drone was when it took the frame (NED, shape (3,))."""
    return pose.position


def pixel_ray_ned(pose: Pose, pixel: tuple[float, float], camera: CameraIntrinsics) -> np.ndarray:
    """Unit NED direction of the ray through pixel (u, v) for a nadir camera on a body at `pose`."""
    u, v = pixel
    ray_body = np.array([-(v - camera.cy) / camera.fy, (u - camera.cx) / camera.fx, 1.0])
    ray_ned = body_to_ned(pose.roll, pose.pitch, pose.yaw) @ ray_body
    unit: np.ndarray = ray_ned / float(np.linalg.norm(ray_ned))
    return unit


def ground_point(pose: Pose, pixel: tuple[float, float], camera: CameraIntrinsics) -> np.ndarray | None:
    """NED point (z = 0) seen at `pixel`, or None when the ray does not reach the ground.

    None when the camera is at or below the ground (down >= 0) or the ray points level or upward.
    """
    if not all(math.isfinite(v) for v in (*pixel, pose.north, pose.east, pose.down, pose.roll, pose.pitch, pose.yaw)):
        raise ValueError(f"ground_point needs finite inputs, got pixel={pixel}, pose={pose}")
    if pose.down >= 0:
        return None
    ray = pixel_ray_ned(pose, pixel, camera)
    if ray[2] < MIN_RAY_DESCENT:
        return None
    distance = -pose.down / ray[2]
    return np.array([pose.north + distance * ray[0], pose.east + distance * ray[1], 0.0])
