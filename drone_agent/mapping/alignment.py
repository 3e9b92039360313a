"""Closed-form point-set alignment, B = R·A + T, batched over many hypotheses at once.

Two models: yaw + translation (4-DoF, nadir camera with gravity known) and the paper's full Kabsch/SVD
(6-DoF, with the reflection guard). Each also says whether its points are too degenerate to trust.
"""
from __future__ import annotations

from enum import Enum

import numpy as np


class Model(str, Enum):
    """Which transform family to estimate; the minimal sample size follows from it."""

    YAW4 = "yaw4"
    RIGID6 = "rigid6"

    @property
    def minimal_sample(self) -> int:
        return 2 if self is Model.YAW4 else 3


def _centred(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centroid = points.mean(axis=-2, keepdims=True)
    return points - centroid, centroid[..., 0, :]


def fit_yaw_batch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares yaw + translation for stacks (h, k, 3) of matched points: (h, 3, 3), (h, 3)."""
    ca, mean_a = _centred(a)
    cb, mean_b = _centred(b)
    cross = np.sum(ca[..., 0] * cb[..., 1] - ca[..., 1] * cb[..., 0], axis=-1)
    dot = np.sum(ca[..., 0] * cb[..., 0] + ca[..., 1] * cb[..., 1], axis=-1)
    yaw = np.arctan2(cross, dot)
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = np.zeros(yaw.shape + (3, 3))
    rotation[..., 0, 0], rotation[..., 0, 1] = c, -s
    rotation[..., 1, 0], rotation[..., 1, 1] = s, c
    rotation[..., 2, 2] = 1.0
    translation = mean_b - np.einsum("hij,hj->hi", rotation, mean_a)
    return rotation, translation


def fit_rigid_batch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch (paper III.B.3): centroids, SVD of the covariance, reflection guard, then T."""
    ca, mean_a = _centred(a)
    cb, mean_b = _centred(b)
    covariance = np.einsum("hki,hkj->hij", ca, cb)
    u, _, vt = np.linalg.svd(covariance)
    v = np.swapaxes(vt, -1, -2)
    ut = np.swapaxes(u, -1, -2)
    sign = np.sign(np.linalg.det(v @ ut))
    sign[sign == 0] = 1.0
    correction = np.zeros(covariance.shape)
    correction[..., 0, 0] = 1.0
    correction[..., 1, 1] = 1.0
    correction[..., 2, 2] = sign
    rotation = v @ correction @ ut
    translation = mean_b - np.einsum("hij,hj->hi", rotation, mean_a)
    return rotation, translation


def fit_batch(model: Model, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fit `model` to each stack of matched points."""
    return fit_yaw_batch(a, b) if model is Model.YAW4 else fit_rigid_batch(a, b)


def spread_batch(model: Model, points: np.ndarray) -> np.ndarray:
    """How well each stack (h, k, 3) pins the model down, in metres (0 = degenerate).

    4-DoF: RMS horizontal distance from the centroid (one point, or all stacked vertically, gives 0).
    6-DoF: RMS extent along the second principal axis (collinear points give 0).
    """
    centred, _ = _centred(points)
    k = points.shape[-2]
    if model is Model.YAW4:
        return np.asarray(np.sqrt(np.mean(np.sum(centred[..., :2] ** 2, axis=-1), axis=-1)))
    singular = np.linalg.svd(centred, compute_uv=False)
    return np.asarray(singular[..., 1] / np.sqrt(k))


def residuals_batch(rotation: np.ndarray, translation: np.ndarray, a: np.ndarray,
                    b: np.ndarray) -> np.ndarray:
    """Distances |R·a + T - b| for h hypotheses against n matches: shape (h, n).

    Axis by axis on (h, n) planes: a batched (n, 3) @ (3, 3) product per hypothesis costs far more.
    """
    total = np.zeros((rotation.shape[0], a.shape[0]))
    for i in range(3):
        axis = translation[:, i, None] - b[None, :, i]
        for j in range(3):
            axis = axis + rotation[:, i, j, None] * a[None, :, j]
        total += axis * axis
    return np.asarray(np.sqrt(total))
