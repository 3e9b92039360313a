"""A rigid transform between two local frames, p_to = R @ p_from + t, and its algebra."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def yaw_rotation(yaw: float) -> np.ndarray:
    """Rotation by `yaw` radians about the z (down) axis of a NED frame."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class RigidTransform:
    """Maps points of one frame into another: B = R·A + T (the paper's III.B.3 convention)."""

    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self) -> None:
        rotation = np.array(self.rotation, dtype=np.float64)
        translation = np.array(self.translation, dtype=np.float64).reshape(-1)
        if rotation.shape != (3, 3) or translation.shape != (3,):
            raise ValueError("rotation must be 3x3 and translation of length 3")
        if not (np.all(np.isfinite(rotation)) and np.all(np.isfinite(translation))):
            raise ValueError("transform must be finite")
        rotation.setflags(write=False)
        translation.setflags(write=False)
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "translation", translation)

    @classmethod
    def identity(cls) -> RigidTransform:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_yaw(cls, yaw: float, translation: np.ndarray) -> RigidTransform:
        return cls(yaw_rotation(yaw), translation)

    @property
    def yaw(self) -> float:
        """Heading part of the rotation (radians), exact for 4-DoF transforms."""
        return math.atan2(float(self.rotation[1, 0]), float(self.rotation[0, 0]))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform (n, 3) points (or one (3,) point)."""
        pts = np.asarray(points, dtype=np.float64)
        return np.asarray(pts @ self.rotation.T + self.translation)

    def compose(self, first: RigidTransform) -> RigidTransform:
        """self ∘ first: apply `first`, then self."""
        return RigidTransform(self.rotation @ first.rotation,
                              self.rotation @ first.translation + self.translation)

    def inverse(self) -> RigidTransform:
        rt = self.rotation.T
        return RigidTransform(rt, -rt @ self.translation)

    def rotation_angle_to(self, other: RigidTransform) -> float:
        """Angle (radians) of the rotation separating self from other."""
        relative = self.rotation.T @ other.rotation
        return math.acos(max(-1.0, min(1.0, (float(np.trace(relative)) - 1.0) / 2.0)))
