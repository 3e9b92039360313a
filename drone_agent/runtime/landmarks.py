"""From a stamped frame and the pose at its capture to new own landmarks (detector, filter, position).

Pure glue over perception and navigation: no I/O. The agent numbers, stores and publishes what
this returns.
"""
from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drone_agent.navigation.geolocation import CameraIntrinsics, capture_position, ground_point
from drone_agent.navigation.pose import Pose, PoseOutOfRange
from drone_agent.perception.descriptor import DEFAULT_SCHEME, landmark_histogram
from drone_agent.perception.detector import LandmarkCandidate, LandmarkDetector
from drone_agent.perception.duplicates import DuplicateFilter
from drone_agent.perception.frames import Grid, InvalidFrame

# Position uncertainty of a ground point: a floor for the pose, plus a share of the height for
# attitude and flat-ground errors (1° of tilt at 100 m moves the ground point by ~1.7 m).
SIGMA_FLOOR_M = 1.0
SIGMA_PER_HEIGHT = 0.02

# "The pose at host time t", raising PoseOutOfRange when it is not known (PoseFeed.at).
PoseLookup = Callable[[float], Pose]


@dataclass(frozen=True)
class Observation:
    """A kept landmark, not yet numbered: where it is (own local NED), what it looks like, its frame."""

    captured_at: float
    position: tuple[float, float, float]
    sigma: float
    histogram: np.ndarray
    density: float
    frame: np.ndarray
    pixel: tuple[float, float]  # where in the frame the ground point `position` is


def intrinsics_from_fov(width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
    """A centred pinhole with square pixels and the given horizontal field of view."""
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return CameraIntrinsics(fx, fx, width / 2.0, height / 2.0)


class LandmarkPipeline:
    """Runs every frame through RDE; turns each drop's minimum into an Observation or a counted skip."""

    def __init__(
        self,
        *,
        grid: Grid,
        k_sigma: float,
        warmup: int,
        duplicate_threshold: float,
        duplicate_radius_m: float | None,
        camera: CameraIntrinsics | None,
        hfov_deg: float,
        ground_points: bool = True,
        scheme: str = DEFAULT_SCHEME,
    ) -> None:
        self.detector = LandmarkDetector(grid, k=k_sigma, warmup=warmup)
        self.duplicates = DuplicateFilter(threshold=duplicate_threshold, radius_m=duplicate_radius_m)
        self.camera = camera
        self.hfov_deg = hfov_deg
        self.ground_points = ground_points
        self.scheme = scheme
        self.skipped: Counter[str] = Counter()

    def process(self, image: np.ndarray, t: float, pose_at: PoseLookup) -> list[Observation]:
        """One frame in; the landmarks whose drops ended with it, after the duplicate filter."""
        return self.observe(self.detect(image, t), pose_at)

    def detect(self, image: np.ndarray, t: float) -> list[LandmarkCandidate]:
        """One frame through RDE: the candidates whose drops ended with it (no pose needed yet)."""
        try:
            return self.detector.update(image, t)
        except InvalidFrame as error:
            self.skipped[f"frame_{error.reason}"] += 1
            return []

    def remember(self, histogram: np.ndarray, position: tuple[float, float, float]) -> None:
        """An own landmark kept before a restart: seeing its place again is a duplicate, as without it."""
        self.duplicates.admit(histogram, np.array(position))

    def finish(self, pose_at: PoseLookup) -> list[Observation]:
        """End of stream: drops still open become landmarks too."""
        return self.observe(self.detector.finish(), pose_at)

    def observe(self, candidates: list[LandmarkCandidate], pose_at: PoseLookup) -> list[Observation]:
        """Candidates placed with the pose at their capture and filtered for duplicates."""
        kept = []
        for candidate in candidates:
            try:
                pose = pose_at(candidate.t)
            except PoseOutOfRange:
                self.skipped["no_pose"] += 1
                continue
            position = self._position(candidate, pose)
            if position is None:
                self.skipped["no_ground_point"] += 1
                continue
            histogram = landmark_histogram(candidate.frame, candidate.rect, self.scheme)
            if not self.duplicates.admit(histogram, position).kept:
                self.skipped["duplicate"] += 1
                continue
            height = max(0.0, -pose.down)
            kept.append(
                Observation(
                    captured_at=candidate.t,
                    position=(float(position[0]), float(position[1]), float(position[2])),
                    sigma=SIGMA_FLOOR_M + SIGMA_PER_HEIGHT * height,
                    histogram=histogram,
                    density=float(min(1.0, max(0.0, candidate.density))),
                    frame=candidate.frame,
                    pixel=candidate.pixel,
                )
            )
        return kept

    def _position(self, candidate: LandmarkCandidate, pose: Pose) -> np.ndarray | None:
        if not self.ground_points:
            return capture_position(pose)
        if self.camera is None:
            height, width = candidate.frame.shape[:2]
            self.camera = intrinsics_from_fov(width, height, self.hfov_deg)
        return ground_point(pose, candidate.pixel, self.camera)
