"""Merge two real flights cut from the phantom3-village survey and compare with the trajectory's truth.

The survey is split at the middle of its time span into two "drones" (no frame in both). Each runs its
own LandmarkDetector; a landmark's position is the ground point under its pixel (the novelty in its
bin, see detector.novelty_pixel), cast with the trajectory pose, intrinsics fx=fy=1220/3, cx=320,
cy=180 and the survey's fitted ground plane, then written in that flight's own start frame (NED,
origin on the ground under its first pose) turned by an arbitrary yaw. The global map's b_from_a is
compared with the transform those frames imply, and each stage is scored against truth: detection
(shared places), descriptor, matching, estimation.
Usage: python -m tools.eval_real_merge [DATA_DIR] [--threshold-m M] [--min-correlation C] [--top-k K]
       [--max-false-alarms F]   (e.g. --top-k 3 --threshold-m 10 --max-false-alarms inf)
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
from dataclasses import dataclass, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drone_agent.mapping.alignment import fit_yaw_batch  # noqa: E402
from drone_agent.mapping.global_map import OriginSet, align_pair, build_global_map, pair_seed  # noqa: E402
from drone_agent.mapping.landmark import MapLandmark  # noqa: E402
from drone_agent.mapping.params import MappingParams  # noqa: E402
from drone_agent.mapping.ransac import robust_align  # noqa: E402
from drone_agent.mapping.transform import RigidTransform  # noqa: E402
from drone_agent.perception.descriptor import landmark_histogram  # noqa: E402
from drone_agent.perception.similarity import correlation_matrix  # noqa: E402
from drone_agent.perception.detector import LandmarkDetector  # noqa: E402
from drone_agent.perception.frames import Grid  # noqa: E402
from tools.eval_descriptor import ground_plane, project  # noqa: E402

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "phantom3-village"
FLIGHT_YAWS_DEG = {"f1": 37.0, "f2": -121.0}
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
SAME_PLACE_M = 10.0  # two landmarks are the same place when their true ground points are this close


@dataclass(frozen=True)
class Flight:
    """One half of the survey as a drone would hold it: landmarks in its own frame, and the truth."""

    origin: str
    landmarks: list[MapLandmark]
    local_from_world: RigidTransform  # world = the survey's frame turned to NED
    world_points: np.ndarray  # true ground points (NED) of the landmarks, for scoring only


@dataclass(frozen=True)
class MergeReport:
    """The figures of one evaluation, stage by stage."""

    landmarks: tuple[int, int]
    shared_places: int
    shared_pairs_above_threshold: int
    pairs_above_threshold: int
    candidates: int
    true_candidates: int
    accepted: bool
    reason: str
    inliers: int
    true_inliers: int
    rms_m: float
    false_alarms: float
    yaw_error_deg: float
    translation_error_m: float
    map_error_m: float
    oracle_yaw_error_deg: float
    oracle_translation_error_m: float

    def lines(self) -> list[str]:
        return [
            f"detection: {self.landmarks[0]} + {self.landmarks[1]} landmarks; flight-1 landmarks with a "
            f"flight-2 landmark within {SAME_PLACE_M:g} m (true shared places): {self.shared_places}",
            f"descriptor: pairs with correlation >= threshold: {self.pairs_above_threshold}, of which true "
            f"(< {SAME_PLACE_M:g} m): {self.shared_pairs_above_threshold}",
            f"matching: {self.candidates} candidates, {self.true_candidates} of them true "
            f"(< {SAME_PLACE_M:g} m apart after the true alignment)",
            f"estimation: {'accepted' if self.accepted else 'rejected'} ({self.reason}), inliers {self.inliers} "
            f"({self.true_inliers} true), rms {self.rms_m:.2f} m, chance would give {self.false_alarms:.3g} such fits",
            f"errors: yaw {self.yaw_error_deg:.2f} deg, translation {self.translation_error_m:.2f} m, "
            f"flight-1 landmarks displaced by {self.map_error_m:.2f} m RMS",
            f"oracle (4-DoF fit on every true pair, no matching): yaw {self.oracle_yaw_error_deg:.2f} deg, "
            f"translation {self.oracle_translation_error_m:.2f} m",
        ]


def survey(data: Path) -> tuple[np.ndarray, list[Path]]:
    """Trajectory rows (t x y z qx qy qz qw) and the frame paths that have a pose, in time order."""
    trajectory = np.loadtxt(data / "trajectory.txt")
    times = {f"{t:.6f}" for t in trajectory[:, 0]}
    paths = sorted((p for p in (data / "frames").glob("*.jpg") if p.stem in times), key=lambda p: float(p.stem))
    return trajectory, paths


def start_frame(first_pose: np.ndarray, plane: tuple[np.ndarray, np.ndarray], yaw_deg: float) -> RigidTransform:
    """local_from_world: origin on the ground under the first pose, axes NED turned by yaw_deg."""
    start = ENU_TO_NED @ np.append(project(np.array([[320.0, 180.0]]), first_pose, plane)[0], plane[0][2])
    turn = RigidTransform.from_yaw(math.radians(yaw_deg), np.zeros(3))
    return turn.compose(RigidTransform(np.eye(3), -start))


def fly(origin: str, paths: list[Path], trajectory: np.ndarray, plane: tuple[np.ndarray, np.ndarray],
        yaw_deg: float, grid: Grid | None = None) -> Flight:
    """Run one detector over one flight's frames and turn each landmark into a MapLandmark."""
    row_of = {f"{t:.6f}": i for i, t in enumerate(trajectory[:, 0])}
    detector, found = LandmarkDetector(grid), []
    for path in paths:
        frame = cv2.imread(str(path))
        if frame is not None:
            found += detector.update(frame, float(path.stem))
    found += detector.finish()
    local_from_world = start_frame(trajectory[row_of[paths[0].stem]], plane, yaw_deg)
    landmarks, world_points = [], []
    for seq, candidate in enumerate(found):
        pose = trajectory[row_of[f"{candidate.t:.6f}"]]
        ground_enu = np.append(project(np.array([candidate.pixel]), pose, plane)[0], 0.0)
        ground_enu[2] = plane[0][2] - (plane[1][0] * (ground_enu[0] - plane[0][0])
                                       + plane[1][1] * (ground_enu[1] - plane[0][1])) / plane[1][2]
        world = ENU_TO_NED @ ground_enu
        histogram = landmark_histogram(candidate.frame, candidate.rect)
        landmarks.append(MapLandmark(origin, seq, local_from_world.apply(world), histogram))
        world_points.append(world)
    return Flight(origin, landmarks, local_from_world, np.array(world_points).reshape(-1, 3))


def split_flights(data: Path, grid: Grid | None = None) -> tuple[Flight, Flight]:
    """The survey cut at the middle of its time span into two flights, each in its own frame.

    `grid` is the detector's (default: the paper's 3x3 bins).
    """
    trajectory, paths = survey(data)
    middle = (float(paths[0].stem) + float(paths[-1].stem)) / 2.0
    plane = ground_plane(data / "config.cfg")
    first = [p for p in paths if float(p.stem) < middle]
    second = [p for p in paths if float(p.stem) >= middle]
    return (fly("f1", first, trajectory, plane, FLIGHT_YAWS_DEG["f1"], grid),
            fly("f2", second, trajectory, plane, FLIGHT_YAWS_DEG["f2"], grid))


def evaluate(one: Flight, two: Flight, params: MappingParams) -> MergeReport:
    """Merge the two flights and score every stage against the trajectory's truth."""
    truth = two.local_from_world.compose(one.local_from_world.inverse())
    same = np.linalg.norm(one.world_points[:, None, :] - two.world_points[None, :, :], axis=2) < SAME_PLACE_M
    corr = correlation_matrix(np.array([lm.histogram for lm in one.landmarks]),
                              np.array([lm.histogram for lm in two.landmarks]))
    stats = build_global_map(one.landmarks + two.landmarks, params).pairs[(one.origin, two.origin)]
    side_one, side_two = OriginSet.of(one.origin, one.landmarks), OriginSet.of(two.origin, two.landmarks)
    match = align_pair(side_one, side_two, params).match
    rerun = robust_align(side_one.positions[match.index_a], side_two.positions[match.index_b], params,
                         np.random.default_rng(pair_seed(one.origin, two.origin)))
    if (rerun.accepted, rerun.inliers) != (stats.accepted, stats.inliers):
        raise RuntimeError("re-running the pair's RANSAC did not reproduce the global map's result")
    true_match = same[side_one.seqs[match.index_a], side_two.seqs[match.index_b]]
    yaw_error = translation_error = map_error = math.nan
    if stats.b_from_a is not None:
        yaw_error, translation_error = transform_errors(stats.b_from_a, truth)
        shift = stats.b_from_a.apply(side_one.positions) - truth.apply(side_one.positions)
        map_error = float(np.sqrt(np.mean(np.sum(shift ** 2, axis=1))))
    first, second = np.nonzero(same)
    rotation, translation = fit_yaw_batch(side_one.positions[first][None], side_two.positions[second][None])
    oracle = transform_errors(RigidTransform(rotation[0], translation[0]), truth)
    return MergeReport((len(one.landmarks), len(two.landmarks)), int(np.any(same, axis=1).sum()),
                       int(np.sum(same & (corr >= params.min_correlation))),
                       int(np.sum(corr >= params.min_correlation)), stats.candidates,
                       int(true_match.sum()), stats.accepted, stats.reason, stats.inliers,
                       int(np.sum(true_match & rerun.inlier_mask)), stats.rms_m, stats.false_alarms,
                       yaw_error, translation_error, map_error, *oracle)


def transform_errors(found: RigidTransform, truth: RigidTransform) -> tuple[float, float]:
    """Yaw error (degrees) and translation error (metres) of b_from_a against the truth."""
    yaw = abs(math.degrees(math.remainder(found.yaw - truth.yaw, 2 * math.pi)))
    return yaw, float(np.linalg.norm(found.translation - truth.translation))


def main(data: Path, params: MappingParams) -> MergeReport:
    one, two = split_flights(data)
    report = evaluate(one, two, params)
    print(f"phantom3-village split in two flights; params: {params}")
    for line in report.lines():
        print("  " + line)
    return report


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--threshold-m", type=float, default=MappingParams().inlier_threshold_m)
    parser.add_argument("--min-correlation", type=float, default=MappingParams().min_correlation)
    parser.add_argument("--top-k", type=int, default=MappingParams().top_k)
    parser.add_argument("--max-false-alarms", type=float, default=MappingParams().max_false_alarms,
                        help="a contrario bound; inf turns the significance test off")
    arguments = parser.parse_args()
    main(arguments.data, replace(MappingParams(), inlier_threshold_m=arguments.threshold_m,
                                 fusion_radius_m=arguments.threshold_m, min_correlation=arguments.min_correlation,
                                 top_k=arguments.top_k, max_false_alarms=arguments.max_false_alarms))
