"""Seeded synthetic landmark sets with known frames, for tests, benchmarks and the simulator's checks.

A world of places (ground points with distinct histograms); each origin sees some of them in its own
frame (origin_from_world known), with position noise, and can carry wrong histograms (a derangement
of a fraction of its landmarks) so that histogram matching yields a known share of wrong pairs.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drone_agent.mapping.landmark import HISTOGRAM_BINS, MapLandmark
from drone_agent.mapping.transform import RigidTransform


@dataclass(frozen=True)
class World:
    """Places on flat ground (NED, z = 0) and each place's own histogram."""

    positions: np.ndarray
    histograms: np.ndarray


def random_histograms(rng: np.random.Generator, count: int, support: int = 64) -> np.ndarray:
    """Peaky uint8 histograms (max bin 255) on `support` random bins, as sparse as real ground's
    (the survey's HSV bin histograms use a median 59 of 512 bins); pairwise correlations sit near 0."""
    raw = rng.gamma(0.5, size=(count, HISTOGRAM_BINS))
    keep = np.argsort(rng.random((count, HISTOGRAM_BINS)), axis=1)[:, :support]
    sparse = np.zeros_like(raw)
    np.put_along_axis(sparse, keep, np.take_along_axis(raw, keep, axis=1), axis=1)
    return np.asarray(np.rint(255.0 * sparse / sparse.max(axis=1, keepdims=True)).astype(np.uint8))


def random_world(rng: np.random.Generator, places: int, extent_m: tuple[float, float]) -> World:
    """`places` ground points spread uniformly over extent_m (north, east) metres."""
    xy = rng.uniform((0.0, 0.0), extent_m, size=(places, 2))
    positions = np.column_stack([xy, np.zeros(places)])
    return World(positions, random_histograms(rng, places))


def random_pose(rng: np.random.Generator, max_offset_m: float, full_rotation: bool = False) -> RigidTransform:
    """An origin_from_world transform: any yaw and offset, and roll/pitch too when full_rotation."""
    offset = rng.uniform(-max_offset_m, max_offset_m, size=3)
    if not full_rotation:
        return RigidTransform.from_yaw(float(rng.uniform(-np.pi, np.pi)), offset * (1.0, 1.0, 0.1))
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return RigidTransform(rotation, offset)


def derangement(rng: np.random.Generator, count: int) -> np.ndarray:
    """A random single-cycle permutation: no element keeps its place (identity when count < 2)."""
    order = rng.permutation(count)
    mapping = np.arange(count)
    if count >= 2:
        mapping[order] = np.roll(order, -1)
    return mapping


def observe(world: World, origin: str, place_ids: Sequence[int] | np.ndarray, origin_from_world: RigidTransform,
            rng: np.random.Generator, position_noise_m: float = 0.0, wrong_fraction: float = 0.0,
            histogram_noise: float = 8.0, first_seq: int = 0) -> list[MapLandmark]:
    """Landmarks of `origin` for the given places; `wrong_fraction` of them swap histograms among themselves."""
    ids = np.asarray(place_ids, dtype=np.int64)
    local = origin_from_world.apply(world.positions[ids]) + rng.normal(0.0, position_noise_m, (ids.size, 3))
    histogram_source = ids.copy()
    wrong = np.sort(rng.choice(ids.size, size=int(round(wrong_fraction * ids.size)), replace=False))
    histogram_source[wrong] = ids[wrong][derangement(rng, wrong.size)]
    noisy = world.histograms[histogram_source].astype(np.float64) + rng.normal(0.0, histogram_noise,
                                                                              (ids.size, HISTOGRAM_BINS))
    histograms = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return [MapLandmark(origin, first_seq + k, local[k], histograms[k]) for k in range(ids.size)]
