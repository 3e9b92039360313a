"""Which descriptor matches better on the real survey: a histogram of the whole frame or of the bin?

Runs the detector over ../shared/data/phantom3-village, projects each landmark's frame and bin onto
the survey's ground plane with the trajectory's camera poses, and for landmark pairs from different
strips compares histogram correlation with ground truth. Prints precision and recall at the 0.6
match threshold for each region (frame, bin) and colour scheme (hsv888, bgr888).
Usage: python tools/eval_descriptor.py [DATA_DIR]
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drone_agent.perception.descriptor import SCHEMES, colour_histogram
from drone_agent.perception.similarity import correlation_matrix
from drone_agent.perception.detector import LandmarkCandidate, LandmarkDetector

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "phantom3-village"
MATCH_THRESHOLD = 0.6
OVERLAP_TRUTH = 0.5  # a pair is the same place when its described footprints overlap this much
DISTANCE_TRUTH_M = 25.0  # or when the two landmark ground points are this close
FX = FY = 1220.0 / 3.0
CX, CY = 960.0 / 3.0, 540.0 / 3.0


@dataclass(frozen=True)
class Landmark:
    """One detected landmark with its footprints on the ground and its strip of the lawnmower."""

    candidate: LandmarkCandidate
    strip: int
    frame_footprint: np.ndarray
    bin_footprint: np.ndarray
    ground_point: np.ndarray


def rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def ground_plane(config: Path) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit normal of the ground plane the survey's config fits (`Plane=x y z qx qy qz qw`)."""
    for line in config.read_text().splitlines():
        if line.startswith("Plane="):
            values = np.array([float(v) for v in line.split("=", 1)[1].split()])
            return values[:3], rotation(values[3:]) @ np.array([0.0, 0.0, 1.0])
    raise ValueError(f"no Plane= line in {config}")


def project(pixels: np.ndarray, pose: np.ndarray, plane: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Ground (x, y) of pixels (N, 2) seen from a camera pose (t x y z qx qy qz qw, camera to world)."""
    origin, normal = plane
    position, rot = pose[1:4], rotation(pose[4:8])
    rays = np.column_stack([(pixels[:, 0] - CX) / FX, (pixels[:, 1] - CY) / FY, np.ones(len(pixels))]) @ rot.T
    scale = ((origin - position) @ normal) / (rays @ normal)
    ground: np.ndarray = (position + scale[:, None] * rays)[:, :2]
    return ground


def rect_corners(x: float, y: float, w: float, h: float) -> np.ndarray:
    return np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]], dtype=np.float64)


def strips(trajectory: np.ndarray, smooth: int = 5) -> np.ndarray:
    """Lawnmower strip number per pose: a new strip whenever the track turns by more than 90 degrees."""
    xy = trajectory[:, 1:3]
    velocity = np.gradient(xy, axis=0)
    kernel = np.ones(smooth) / smooth
    velocity = np.column_stack([np.convolve(velocity[:, i], kernel, mode="same") for i in range(2)])
    ids, current, reference = np.zeros(len(xy), dtype=int), 0, velocity[0]
    for i, v in enumerate(velocity):
        if v @ reference < 0:
            current, reference = current + 1, v
        ids[i] = current
    return ids


def detect(data: Path) -> list[Landmark]:
    """Every landmark the detector finds over the survey, with its ground-truth geometry."""
    trajectory = np.loadtxt(data / "trajectory.txt")
    row_of_name = {f"{t:.6f}": i for i, t in enumerate(trajectory[:, 0])}
    strip_of, plane = strips(trajectory), ground_plane(data / "config.cfg")
    detector, found, row_of_time = LandmarkDetector(), [], {}
    for path in sorted((data / "frames").glob("*.jpg"), key=lambda p: float(p.stem)):
        frame = cv2.imread(str(path))
        if frame is None or path.stem not in row_of_name:
            print(f"skipped {path.name}: unreadable or not in the trajectory")
            continue
        row = row_of_name[path.stem]
        row_of_time[float(trajectory[row, 0])] = row
        found += detector.update(frame, float(trajectory[row, 0]))
    found += detector.finish()
    landmarks = []
    for c in found:
        row = row_of_time[c.t]
        pose = trajectory[row]
        height, width = c.frame.shape[:2]
        landmarks.append(Landmark(
            c, int(strip_of[row]),
            project(rect_corners(0, 0, width, height), pose, plane),
            project(rect_corners(*c.rect), pose, plane),
            project(np.array([c.pixel]), pose, plane)[0],
        ))
    return landmarks


def overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection area over the smaller area of two convex ground polygons."""
    inter, _ = cv2.intersectConvexConvex(a.astype(np.float32), b.astype(np.float32))
    smaller = min(cv2.contourArea(a.astype(np.float32)), cv2.contourArea(b.astype(np.float32)))
    return float(inter) / smaller if smaller > 0 else 0.0


def precision_recall(predicted: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    hits = int(np.sum(predicted & truth))
    precision = hits / predicted.sum() if predicted.sum() else float("nan")
    return precision, hits / truth.sum() if truth.sum() else float("nan")


def auc(score: np.ndarray, truth: np.ndarray) -> float:
    """Probability that a true pair scores above a false one (ties ignored)."""
    ranks = np.empty(len(score))
    ranks[np.argsort(score, kind="stable")] = np.arange(len(score))
    positives, negatives = int(truth.sum()), int(len(truth) - truth.sum())
    return float((ranks[truth].sum() - positives * (positives - 1) / 2) / (positives * negatives))


def report_line(name: str, corr: np.ndarray, truth: np.ndarray) -> str:
    precision, recall = precision_recall(corr > MATCH_THRESHOLD, truth)
    higher = "  ".join(f">{t}: {precision_recall(corr > t, truth)[0]:5.1%}" for t in (0.8, 0.9))
    return (f"{name:<9} base {truth.mean():5.1%}  precision {precision:5.1%}  recall {recall:5.1%}"
            f"  AUC {auc(corr, truth):.2f}  (precision {higher})")


def main(data: Path) -> None:
    landmarks = detect(data)
    pairs = [(i, j) for i in range(len(landmarks)) for j in range(i + 1, len(landmarks))
             if landmarks[i].strip != landmarks[j].strip]
    first, second = (np.array([p[k] for p in pairs]) for k in (0, 1))
    print(f"phantom3-village: {len(landmarks)} landmarks, {len(set(l.strip for l in landmarks))} strips, "
          f"{len(pairs)} cross-strip pairs; a match is correlation > {MATCH_THRESHOLD}")
    distance = np.linalg.norm(
        np.array([landmarks[i].ground_point - landmarks[j].ground_point for i, j in pairs]), axis=1)
    near = distance < DISTANCE_TRUTH_M
    print(f"truth 'overlap': the described regions' ground footprints overlap >= {OVERLAP_TRUTH:.0%} of the smaller;"
          f"\ntruth 'position': the two landmarks' ground points are < {DISTANCE_TRUTH_M:g} m apart")
    for region in ("frame", "bin"):
        footprint = [l.frame_footprint if region == "frame" else l.bin_footprint for l in landmarks]
        same = np.array([overlap(footprint[i], footprint[j]) >= OVERLAP_TRUTH for i, j in pairs])
        for scheme in SCHEMES:
            hists = np.stack([colour_histogram(
                l.candidate.frame if region == "frame" else l.candidate.bin_pixels(), scheme) for l in landmarks])
            corr = correlation_matrix(hists, hists)[first, second]
            matched = corr > MATCH_THRESHOLD
            print(f"\n{region} histogram, {scheme}: {int(matched.sum())} pairs matched "
                  f"(median correlation {np.median(corr):.2f})")
            print("  " + report_line("overlap", corr, same))
            print("  " + report_line("position", corr, near))


if __name__ == "__main__":
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_DATA
    if not (folder / "trajectory.txt").is_file() or not (folder / "frames").is_dir():
        sys.exit(f"no survey at {folder}: expected frames/ and trajectory.txt (see ../shared/data/README.md)")
    main(folder)
