"""Ground truth of a run and the scores of a recovered map against it (plain numbers and arrays in, no I/O).

Transforms follow the mapping code's convention p_to = R(yaw) @ p_from + t, here in 2-D (north, east).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from drone_agent.navigation.rotation import wrap_angle
from tools.swarm_sim.frames import StartFrame, rotation_2d

if TYPE_CHECKING:  # the truth needs no mapping code to run
    from drone_agent.mapping import RigidTransform


@dataclass(frozen=True)
class Frame2D:
    """A planar rigid transform p_to = R(yaw) @ p_from + (tx, ty)."""

    yaw_rad: float
    tx: float
    ty: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform (..., 2) points."""
        return np.asarray(points, dtype=np.float64) @ rotation_2d(self.yaw_rad).T + np.array([self.tx, self.ty])

    def compose(self, first: Frame2D) -> Frame2D:
        """self after first."""
        t = rotation_2d(self.yaw_rad) @ np.array([first.tx, first.ty]) + np.array([self.tx, self.ty])
        return Frame2D(wrap_angle(self.yaw_rad + first.yaw_rad), float(t[0]), float(t[1]))

    def inverse(self) -> Frame2D:
        t = -rotation_2d(-self.yaw_rad) @ np.array([self.tx, self.ty])
        return Frame2D(wrap_angle(-self.yaw_rad), float(t[0]), float(t[1]))


def frame_2d(transform: RigidTransform) -> Frame2D:
    """A mapping RigidTransform as a planar transform (its yaw and horizontal translation)."""
    return Frame2D(transform.yaw, float(transform.translation[0]), float(transform.translation[1]))


def frame_to_world(start: StartFrame) -> Frame2D:
    """A drone's start frame as the transform local -> world."""
    return Frame2D(start.yaw_rad, start.north_m, start.east_m)


@dataclass(frozen=True)
class RunTruth:
    """Each origin's true start frame in the world."""

    starts: Mapping[str, StartFrame]

    def true_transform(self, origin: str, consensus: str) -> Frame2D:
        """The exact map from `origin`'s local frame into `consensus`'s local frame."""
        for name in (origin, consensus):
            if name not in self.starts:
                raise ValueError(f"unknown origin {name!r}")
        return frame_to_world(self.starts[consensus]).inverse().compose(frame_to_world(self.starts[origin]))

    def to_dict(self) -> dict[str, dict[str, float]]:
        return {o: {"north_m": s.north_m, "east_m": s.east_m, "yaw_rad": s.yaw_rad}
                for o, s in sorted(self.starts.items())}

    @classmethod
    def from_dict(cls, data: Mapping[str, Mapping[str, float]]) -> RunTruth:
        """Inverse of to_dict; a missing or non-finite field raises ValueError."""
        starts = {}
        for origin, fields in data.items():
            try:
                values = [float(fields[k]) for k in ("north_m", "east_m", "yaw_rad")]
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"bad start frame for {origin!r}: {exc}") from exc
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"non-finite start frame for {origin!r}")
            starts[str(origin)] = StartFrame(*values)
        return cls(starts)


@dataclass(frozen=True)
class FrameError:
    """How far an origin's recovered frame is from the truth."""

    yaw_deg: float
    translation_m: float


def frame_errors(truth: RunTruth, consensus: str, estimated: Mapping[str, Frame2D]) -> dict[str, FrameError]:
    """For each origin, |yaw| and |translation| error of its estimated (origin -> consensus) transform."""
    return {origin: _frame_error(estimate, truth.true_transform(origin, consensus))
            for origin, estimate in sorted(estimated.items())}


def fitted_frame_errors(truth: RunTruth, consensus_to_world: Frame2D, estimated: Mapping[str, Frame2D]
                        ) -> dict[str, FrameError]:
    """For each origin, |yaw| and |translation| error of its estimated frame placed in the world by the
    consensus frame's best rigid fit (the fit that scores the landmarks), against its true start frame.

    frame_errors measures from the consensus origin, which is exact by definition, so a frame's error
    there includes every error of the chain to it; here no origin is the reference, as trajectories are
    scored (absolute trajectory error) after one alignment of the whole estimate to the truth."""
    return {origin: _frame_error(consensus_to_world.compose(estimate), frame_to_world(truth.starts[origin]))
            for origin, estimate in sorted(estimated.items())}


def transform_errors(truth: RunTruth, accepted: Mapping[tuple[str, str], Frame2D],
                     at: Mapping[tuple[str, str], np.ndarray]) -> dict[tuple[str, str], FrameError]:
    """For each accepted (from, to) transform, |yaw| error against the true one and how far it puts the
    point `at[pair]` (from's local north, east: where the two drones share ground) from where the truth does.

    Measured at the shared ground, not at from's origin, where a right alignment a degree off lands metres
    away for every hundred metres between the two."""
    errors = {}
    for pair, estimate in sorted(accepted.items()):
        true = truth.true_transform(*pair)
        point = np.asarray(at[pair], dtype=np.float64).reshape(1, 2)
        errors[pair] = FrameError(abs(math.degrees(wrap_angle(estimate.yaw_rad - true.yaw_rad))),
                                  float(np.linalg.norm(estimate.apply(point) - true.apply(point))))
    return errors


def _frame_error(estimate: Frame2D, true: Frame2D) -> FrameError:
    return FrameError(abs(math.degrees(wrap_angle(estimate.yaw_rad - true.yaw_rad))),
                      math.hypot(estimate.tx - true.tx, estimate.ty - true.ty))


def _paired_points(source: np.ndarray, target: np.ndarray, minimum: int) -> tuple[np.ndarray, np.ndarray]:
    src = np.asarray(source, dtype=np.float64)
    dst = np.asarray(target, dtype=np.float64)
    if src.ndim != 2 or src.shape[1] != 2 or src.shape != dst.shape:
        raise ValueError(f"expected two (n, 2) arrays of equal shape, got {src.shape} and {dst.shape}")
    if len(src) < minimum:
        raise ValueError(f"need at least {minimum} point pairs, got {len(src)}")
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise ValueError("points must be finite")
    return src, dst


def rigid_fit_2d(source: np.ndarray, target: np.ndarray) -> Frame2D:
    """Least-squares yaw + translation with target ~ R @ source + t (2-D Kabsch, no scale)."""
    src, dst = _paired_points(source, target, minimum=2)
    src_mean, dst_mean = src.mean(axis=0), dst.mean(axis=0)
    cov = (src - src_mean).T @ (dst - dst_mean)
    yaw = math.atan2(cov[0, 1] - cov[1, 0], cov[0, 0] + cov[1, 1])
    t = dst_mean - rotation_2d(yaw) @ src_mean
    return Frame2D(yaw, float(t[0]), float(t[1]))


@dataclass(frozen=True)
class LandmarkFit:
    """The best rigid fit of the fused map onto the world and the RMS of what is left."""

    consensus_to_world: Frame2D
    rms_m: float
    count: int


def landmark_rms(fused_consensus: np.ndarray, true_world: np.ndarray) -> LandmarkFit:
    """RMS error of fused landmark positions (consensus frame) after the best rigid 2-D fit to their true ground."""
    src, dst = _paired_points(fused_consensus, true_world, minimum=2)
    fit = rigid_fit_2d(src, dst)
    residual = fit.apply(src) - dst
    return LandmarkFit(fit, float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))), len(src))


@dataclass(frozen=True)
class Precision:
    """correct / total, with the recall when the number of true positives is known; None when undefined."""

    correct: int
    total: int
    relevant: int | None = None

    @property
    def precision(self) -> float | None:
        return self.correct / self.total if self.total else None

    @property
    def recall(self) -> float | None:
        return self.correct / self.relevant if self.relevant else None


def match_precision(true_a: np.ndarray, true_b: np.ndarray, tolerance_m: float) -> Precision:
    """Share of cross-drone landmark matches whose two landmarks truly lie within tolerance_m on the ground."""
    if len(true_a) == 0 and len(true_b) == 0:
        return Precision(0, 0)
    a, b = _paired_points(true_a, true_b, minimum=1)
    return Precision(int(np.sum(np.linalg.norm(a - b, axis=1) <= tolerance_m)), len(a))


def transform_precision(errors: Mapping[tuple[str, str], FrameError], overlapping: Iterable[frozenset[str]],
                        yaw_tol_deg: float = 5.0, translation_tol_m: float = 10.0) -> Precision:
    """Accepted transforms (their `errors`, see transform_errors) that join truly overlapping origins and agree
    with the truth within tolerance. The recall's denominator is the number of truly overlapping pairs."""
    pairs = {frozenset(p) for p in overlapping}
    correct = sum(1 for pair, error in errors.items() if frozenset(pair) in pairs
                  and error.yaw_deg <= yaw_tol_deg and error.translation_m <= translation_tol_m)
    return Precision(correct, len(errors), len(pairs))


def overlapping_pairs(tracks: Mapping[str, np.ndarray], footprint_radius_m: float, min_shared_m2: float = 400.0,
                      cell_m: float = 5.0) -> set[frozenset[str]]:
    """Pairs of drones whose true ground coverage (tracks swept by a disc of the footprint radius) shares area."""
    if not (footprint_radius_m > 0 and cell_m > 0):
        raise ValueError("footprint_radius_m and cell_m must be > 0")
    names = sorted(tracks)
    clean = {n: np.asarray(tracks[n], dtype=np.float64).reshape(-1, 2) for n in names}
    clean = {n: pts[np.all(np.isfinite(pts), axis=1)] for n, pts in clean.items()}
    names = [n for n in names if len(clean[n])]
    if len(names) < 2:
        return set()
    everything = np.vstack([clean[n] for n in names])
    low = everything.min(axis=0) - footprint_radius_m - cell_m
    shape = np.ceil((everything.max(axis=0) + footprint_radius_m + cell_m - low) / cell_m).astype(int) + 1
    thickness = max(1, int(round(2 * footprint_radius_m / cell_m)))
    masks = np.zeros((len(names), int(shape[0]) * int(shape[1])), np.float32)
    for i, name in enumerate(names):
        mask = np.zeros((int(shape[0]), int(shape[1])), np.uint8)
        cells = np.round((clean[name] - low) / cell_m).astype(np.int32)[:, ::-1]  # (col = east, row = north)
        cv2.polylines(mask, [cells.reshape(-1, 1, 2)], False, 1, thickness)
        masks[i] = mask.ravel()
    shared = (masks @ masks.T) * cell_m * cell_m
    rows, cols = np.nonzero(np.triu(shared >= min_shared_m2, k=1))
    return {frozenset((names[r], names[c])) for r, c in zip(rows, cols)}
