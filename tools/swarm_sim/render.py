"""A pinhole nadir camera that renders the world at a true pose by warping only the window it sees.

Frames follow docs/conventions.md: image up = body forward (+x), image right = body right (+y), optical
axis = body down; the ground is the world's z = 0 plane.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from drone_agent.navigation.rotation import body_to_ned
from tools.swarm_sim.world import OUTSIDE_COLOUR, World, WorldInfo

# Camera axes (OpenCV: x right, y down, z optical) in body FRD: x_cam = y_body, y_cam = -x_body, z_cam = z_body.
CAMERA_FROM_BODY = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
WINDOW_PAD_PX = 3


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics in pixels of the rendered frame."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_hfov(cls, width: int = 640, height: int = 480, hfov_deg: float = 70.0) -> Camera:
        """Square pixels, principal point at the image centre, focal length from the horizontal field of view."""
        if width < 8 or height < 8 or not (1.0 <= hfov_deg <= 150.0):
            raise ValueError(f"camera needs width, height >= 8 and hfov in [1, 150] deg, got "
                             f"{width}x{height}, {hfov_deg}")
        fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width, height, fx, fx, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def ground_to_image_homography(camera: Camera, position_ned: np.ndarray, roll: float, pitch: float,
                               yaw: float) -> np.ndarray:
    """H with [u, v, 1] ~ H @ [north, east, 1] for ground points (z = 0) seen from the pose."""
    c = np.asarray(position_ned, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(c)) and c[2] < 0):
        raise ValueError(f"camera must be finite and above the ground (z < 0), got {c}")
    plane = np.column_stack([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], -c])
    return camera.matrix @ CAMERA_FROM_BODY @ body_to_ned(roll, pitch, yaw).T @ plane


def project_ground(camera: Camera, position_ned: np.ndarray, roll: float, pitch: float, yaw: float,
                   north_east: np.ndarray) -> np.ndarray:
    """Pixel (u, v) of ground point(s) (..., 2), the pinhole model the renderer follows."""
    pts = np.asarray(north_east, dtype=np.float64)
    hom = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], axis=-1)
    img = hom @ ground_to_image_homography(camera, position_ned, roll, pitch, yaw).T
    return img[..., :2] / img[..., 2:3]


def pixel_to_ground(camera: Camera, position_ned: np.ndarray, roll: float, pitch: float, yaw: float,
                    pixels: np.ndarray) -> np.ndarray:
    """Ground point(s) (north, east) seen at pixel(s) (..., 2); a ray that misses the ground raises ValueError."""
    pix = np.asarray(pixels, dtype=np.float64)
    hom = np.concatenate([pix, np.ones(pix.shape[:-1] + (1,))], axis=-1)
    rays_cam = hom @ np.linalg.inv(camera.matrix).T
    rays_ned = rays_cam @ (body_to_ned(roll, pitch, yaw) @ CAMERA_FROM_BODY.T).T
    if np.any(rays_ned[..., 2] <= 1e-6):
        raise ValueError("a pixel ray points at or above the horizon: camera tilted too far")
    c = np.asarray(position_ned, dtype=np.float64).reshape(3)
    scale = -c[2] / rays_ned[..., 2]
    return c[:2] + rays_ned[..., :2] * scale[..., None]


def ground_window(info: WorldInfo, camera: Camera, position_ned: np.ndarray, roll: float, pitch: float,
                  yaw: float) -> tuple[tuple[int, int, int, int], tuple[int, int, int, int]]:
    """The world pixels a frame at the pose reads, (c0, r0, c1, r1): padded for the interpolation, and
    that clipped to the world (empty, c1 <= c0 or r1 <= r0, when the camera sees none of it)."""
    corners = np.array([[0, 0], [camera.width - 1, 0], [camera.width - 1, camera.height - 1],
                        [0, camera.height - 1]], dtype=np.float64)
    footprint = info.world_to_pixel(pixel_to_ground(camera, position_ned, roll, pitch, yaw, corners))
    wanted = (int(math.floor(footprint[:, 0].min())) - WINDOW_PAD_PX,
              int(math.floor(footprint[:, 1].min())) - WINDOW_PAD_PX,
              int(math.ceil(footprint[:, 0].max())) + WINDOW_PAD_PX + 1,
              int(math.ceil(footprint[:, 1].max())) + WINDOW_PAD_PX + 1)
    clipped = (max(0, wanted[0]), max(0, wanted[1]), min(info.width_px, wanted[2]), min(info.height_px, wanted[3]))
    return wanted, clipped


def render(world: World, info: WorldInfo, camera: Camera, position_ned: np.ndarray, roll: float,
           pitch: float, yaw: float) -> np.ndarray:
    """The BGR frame the camera sees at the pose; ground beyond the world is a flat soil colour."""
    h_ground = ground_to_image_homography(camera, position_ned, roll, pitch, yaw)
    wanted, (c0, r0, c1, r1) = ground_window(info, camera, position_ned, roll, pitch, yaw)
    if c1 <= c0 or r1 <= r0:
        return np.full((camera.height, camera.width, 3), OUTSIDE_COLOUR, np.uint8)
    window_to_ground = np.linalg.inv(info.ground_to_pixel_matrix()) @ np.array(
        [[1.0, 0.0, c0], [0.0, 1.0, r0], [0.0, 0.0, 1.0]])
    # A window the world did not clip holds every pixel the interpolation reads (the pad), so
    # replicating its border changes nothing and is faster than the constant soil colour, which only
    # ground beyond the world needs.
    inside = (c0, r0, c1, r1) == wanted
    return cv2.warpPerspective(world.window(r0, r1, c0, c1), h_ground @ window_to_ground,
                               (camera.width, camera.height), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE if inside else cv2.BORDER_CONSTANT,
                               borderValue=OUTSIDE_COLOUR)
