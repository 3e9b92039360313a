"""Closed-form point-set alignment, B = R·A + T, batched over many hypotheses at once.

Two models: yaw + translation (4-DoF, nadir camera with gravity known) and the paper's full Kabsch/SVD
(6-DoF, with the reflection guard). Each also says whether its points are too degenerate to trust.
"""
from __future__ import annotations

from enum import Enum

import numpy as np

PRODUCT_WORTH = 6000  # hypotheses x matches from which one matrix product beats the planes (measured: ~5000)
PRODUCT_BLOCK = 24_000  # entries per product block: cache-sized, and memory stays bounded for any iterations


class Model(str, Enum):
    """Which transform family to estimate; the minimal sample size follows from it."""

    YAW4 = "yaw4"
    RIGID6 = "rigid6"

    @property
    def minimal_sample(self) -> int:
        return 2 if self is Model.YAW4 else 3


def _mean(points: np.ndarray) -> np.ndarray:
    """points.mean(axis=-2), the same bits, without the Python wrapper that costs more than small stacks."""
    return np.asarray(np.add.reduce(points, axis=-2) / points.shape[-2])


def _centred(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centroid = _mean(points)
    return points - centroid[..., None, :], centroid


def fit_yaw_batch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares yaw + translation for stacks (h, k, 3) of matched points: (h, 3, 3), (h, 3)."""
    mean_a, mean_b = _mean(a), _mean(b)
    a_north, a_east = a[..., 0] - mean_a[..., 0, None], a[..., 1] - mean_a[..., 1, None]
    b_north, b_east = b[..., 0] - mean_b[..., 0, None], b[..., 1] - mean_b[..., 1, None]
    cross = np.add.reduce(a_north * b_east - a_east * b_north, axis=-1)
    dot = np.add.reduce(a_north * b_north + a_east * b_east, axis=-1)
    return _yaw_transforms(np.arctan2(cross, dot), mean_a, mean_b)


def fit_yaw_pairs(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """fit_yaw_batch and the spread_batch of both sides for stacks (h, 2, 3) of two matches each.

    The same operations on (h,) columns instead of (h, 2) planes, hence the same bits (a sum of two
    is one addition however it is ordered), for a fraction of the calls. Returns R, T, spread a, b.
    """
    a0, a1, b0, b1 = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    mean_a, mean_b = (a0 + a1) / 2, (b0 + b1) / 2
    a0_north, a0_east = a0[:, 0] - mean_a[:, 0], a0[:, 1] - mean_a[:, 1]
    a1_north, a1_east = a1[:, 0] - mean_a[:, 0], a1[:, 1] - mean_a[:, 1]
    b0_north, b0_east = b0[:, 0] - mean_b[:, 0], b0[:, 1] - mean_b[:, 1]
    b1_north, b1_east = b1[:, 0] - mean_b[:, 0], b1[:, 1] - mean_b[:, 1]
    cross = (a0_north * b0_east - a0_east * b0_north) + (a1_north * b1_east - a1_east * b1_north)
    dot = (a0_north * b0_north + a0_east * b0_east) + (a1_north * b1_north + a1_east * b1_east)
    spread_a = np.sqrt(((a0_north * a0_north + a0_east * a0_east) + (a1_north * a1_north + a1_east * a1_east)) / 2)
    spread_b = np.sqrt(((b0_north * b0_north + b0_east * b0_east) + (b1_north * b1_north + b1_east * b1_east)) / 2)
    rotation, translation = _yaw_transforms(np.arctan2(cross, dot), mean_a, mean_b)
    return rotation, translation, spread_a, spread_b


def _yaw_transforms(yaw: np.ndarray, mean_a: np.ndarray, mean_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations by `yaw` about z, and the translations taking the centroids of a onto those of b."""
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = np.zeros(yaw.shape + (3, 3))
    rotation[..., 0, 0], rotation[..., 0, 1] = c, -s
    rotation[..., 1, 0], rotation[..., 1, 1] = s, c
    rotation[..., 2, 2] = 1.0
    translation = np.empty(mean_b.shape)
    translation[..., 0] = mean_b[..., 0] - (c * mean_a[..., 0] - s * mean_a[..., 1])
    translation[..., 1] = mean_b[..., 1] - (s * mean_a[..., 0] + c * mean_a[..., 1])
    translation[..., 2] = mean_b[..., 2] - mean_a[..., 2]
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
    k = points.shape[-2]
    if model is Model.YAW4:
        mean = _mean(points)
        north, east = points[..., 0] - mean[..., 0, None], points[..., 1] - mean[..., 1, None]
        return np.asarray(np.sqrt(np.add.reduce(north * north + east * east, axis=-1) / k))
    centred, _ = _centred(points)
    singular = np.linalg.svd(centred, compute_uv=False)
    return np.asarray(singular[..., 1] / np.sqrt(k))


def _yaw_only(rotation: np.ndarray) -> bool:
    """True when every matrix of the stack is a turn about z: [[c, -s, 0], [s, c, 0], [0, 0, 1]]."""
    flat = rotation.reshape(-1, 9)
    return bool((flat[:, [2, 5, 6, 7]] == 0.0).all() and (flat[:, 8] == 1.0).all()
                and (flat[:, 4] == flat[:, 0]).all() and (flat[:, 1] == -flat[:, 3]).all())


def squared_residuals_batch(rotation: np.ndarray, translation: np.ndarray, a: np.ndarray, b: np.ndarray,
                            yaw_only: bool | None = None) -> np.ndarray:
    """Squared distances |R·a + T - b|² for h hypotheses against n finite matches: shape (h, n).

    Axis by axis on (h, n) planes, in place (a batched (n, 3) @ (3, 3) product costs far more). For a
    stack of yaws the z row and column are skipped: adding 0·a or multiplying by 1 changes no bit.
    `yaw_only` says whether R is a stack of yaws (as fit_yaw_batch returns); None checks.
    """
    yaw_only = _yaw_only(rotation) if yaw_only is None else yaw_only
    total = np.zeros((rotation.shape[0], a.shape[0]))
    axis, product = np.empty_like(total), np.empty_like(total)
    for i in range(3):
        np.subtract.outer(translation[:, i], b[:, i], out=axis)
        if yaw_only and i == 2:
            axis += a[:, 2]
        else:
            for j in range(2 if yaw_only else 3):
                np.multiply.outer(rotation[:, i, j], a[:, j], out=product)
                axis += product
        axis *= axis
        total += axis
    return total


def _expansion(rotation: np.ndarray, translation: np.ndarray, a: np.ndarray,
               b: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """squared_residuals_batch for a stack of yaws as a product C.T @ F of (9, h) and (9, n), and how
    far off that product may be.

    About the centroids, with p = a - ā, q = b - b̄, d = p_z - q_z, T' = R·ā + T - b̄ = (u, v, w):
    |R·p + T' - q|² = |T'|² + 2(cu + sv)p_x + 2(cv - su)p_y - 2u q_x - 2v q_y + 2w d
                      - 2c(p_x q_x + p_y q_y) - 2s(p_x q_y - p_y q_x) + p_x² + p_y² + q_x² + q_y² + d²,
    up to (c² + s² - 1)(p_x² + p_y²), which is bounded. Rounding (u = 2^-53; S = the largest centred
    value or |T'| plus 1; P = a bound on |a|, |b| and |T| plus 1): the product is within ~200·u·S² of the
    expansion, the centring and the plane computation within ~3000·u·P² of the true residual; the
    bound returned, 1e-11·(S² + P²), is over 25 times both.
    """
    mean_a, mean_b = _mean(a), _mean(b)
    p, q = a - mean_a, b - mean_b
    c, s = rotation[:, 0, 0], rotation[:, 1, 0]
    shift_x = (c * mean_a[0] - s * mean_a[1]) + translation[:, 0] - mean_b[0]
    shift_y = (s * mean_a[0] + c * mean_a[1]) + translation[:, 1] - mean_b[1]
    shift_z = mean_a[2] + translation[:, 2] - mean_b[2]
    coefficients = np.empty((9, c.shape[0]))
    np.add(shift_x * shift_x + shift_y * shift_y, shift_z * shift_z, out=coefficients[0])
    np.multiply(2.0, c * shift_x + s * shift_y, out=coefficients[1])
    np.multiply(2.0, c * shift_y - s * shift_x, out=coefficients[2])
    np.multiply(-2.0, shift_x, out=coefficients[3])
    np.multiply(-2.0, shift_y, out=coefficients[4])
    np.multiply(2.0, shift_z, out=coefficients[5])
    np.multiply(-2.0, c, out=coefficients[6])
    np.multiply(-2.0, s, out=coefficients[7])
    coefficients[8] = 1.0
    p_x, p_y, q_x, q_y = p[:, 0], p[:, 1], q[:, 0], q[:, 1]
    features = np.empty((9, a.shape[0]))
    features[0] = 1.0
    features[1], features[2], features[3], features[4] = p_x, p_y, q_x, q_y
    depth = np.subtract(p[:, 2], q[:, 2], out=features[5])
    np.add(p_x * q_x, p_y * q_y, out=features[6])
    np.subtract(p_x * q_y, p_y * q_x, out=features[7])
    np.add(p_x * p_x + p_y * p_y + q_x * q_x + q_y * q_y, depth * depth, out=features[8])
    centred = max(float(np.abs(p).max()), float(np.abs(q).max()))
    shift = float(np.abs(coefficients[3:6]).max()) / 2.0
    plain = 3.0 * max(float(np.abs(mean_a).max()), float(np.abs(mean_b).max())) + centred + shift  # >= |a|, |b|, |T|
    defect = float(np.abs(c * c + s * s - 1.0).max())
    error = 1e-11 * ((centred + shift + 1.0) ** 2 + (plain + 1.0) ** 2) + 2.0 * defect * centred ** 2
    return coefficients, features, error


def _row_counts(mask: np.ndarray) -> np.ndarray:
    """True entries per row of a boolean (h, n) array (summing bytes is several times np.count_nonzero's speed)."""
    return np.asarray(np.add.reduce(mask.view(np.uint8), axis=1, dtype=np.int32))


def inlier_counts_batch(rotation: np.ndarray, translation: np.ndarray, a: np.ndarray, b: np.ndarray,
                        bound: float, yaw_only: bool | None = None) -> np.ndarray:
    """How many squared_residuals_batch entries of each hypothesis fall below `bound`: shape (h,).

    The same counts as comparing the planes themselves. For many yaws they come from matrix products
    (blocks of hypotheses); entries put within the product's error of the bound are settled on their
    hypothesis' exact row.
    """
    yaw_only = _yaw_only(rotation) if yaw_only is None else yaw_only
    if rotation.shape[0] * a.shape[0] < PRODUCT_WORTH or not yaw_only:
        return _row_counts(squared_residuals_batch(rotation, translation, a, b, yaw_only) < bound)
    coefficients, features, error = _expansion(rotation, translation, a, b)
    counts = np.empty(rotation.shape[0], dtype=np.int32)
    step = max(1, PRODUCT_BLOCK // a.shape[0])
    for start in range(0, rotation.shape[0], step):
        approx = coefficients[:, start:start + step].T @ features
        block = counts[start:start + step]
        block[:] = _row_counts(approx < bound - error)
        near = approx < bound + error
        if np.count_nonzero(near) != block.sum():
            unsure = np.flatnonzero(_row_counts(near) != block)
            exact = squared_residuals_batch(rotation[start + unsure], translation[start + unsure], a, b, yaw_only)
            block[unsure] = _row_counts(exact < bound)
    return counts
