"""Perception benchmark: what landmark detection costs per frame against ORB and a plain frame copy.

Prints the median milliseconds per frame, on one core, of the detection step (RDE + drop tracking),
the descriptor, OpenCV ORB with 500 features and one frame copy, all measured in the same run, and
the ratios the project targets (exit status 1 if one is missed). Needs no data: frames are seeded synthetic 640x480 flights over a
textured ground; the real survey in ../shared/data is measured too when it is present.
Usage: python tools/bench_perception.py [--frames N] [--passes N] [--data DIR | --no-real]
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drone_agent.perception.descriptor import DEFAULT_SCHEME, colour_histogram, landmark_histogram  # noqa: E402
from drone_agent.perception.detector import LandmarkDetector  # noqa: E402

SURVEY = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "phantom3-village"
DETECTION_TARGET_MS = 0.5
ORB_RATIO_TARGET = 10.0
COPY_RATIO_TARGET = 10.0


def synthetic_flight(count: int, seed: int, width: int = 640, height: int = 480) -> list[np.ndarray]:
    """Frames of a camera sliding over a seeded ground: smooth fields, roofs, roads and sensor noise."""
    rng = np.random.default_rng(seed)
    ground_w, ground_h = width + 4 * count + 8, height + 2 * count + 8
    fields = rng.integers(30, 200, size=(ground_h // 40 + 1, ground_w // 40 + 1, 3), dtype=np.uint8)
    ground = cv2.resize(fields, (ground_w, ground_h), interpolation=cv2.INTER_CUBIC)
    for _ in range(ground_w * ground_h // 20000):
        x, y = int(rng.integers(0, ground_w - 60)), int(rng.integers(0, ground_h - 60))
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        cv2.rectangle(ground, (x, y), (x + int(rng.integers(10, 60)), y + int(rng.integers(10, 60))), colour, -1)
    for _ in range(ground_w // 300):
        y = int(rng.integers(0, ground_h))
        cv2.line(ground, (0, y), (ground_w - 1, int(rng.integers(0, ground_h))), (150, 150, 150), 6)
    frames = []
    for i in range(count):
        crop = ground[2 * i : 2 * i + height, 4 * i : 4 * i + width].astype(np.int16)
        noisy = crop + rng.integers(-4, 5, size=crop.shape, dtype=np.int16)
        frames.append(np.clip(noisy, 0, 255).astype(np.uint8))
    return frames


def survey_frames(data: Path, count: int) -> list[np.ndarray]:
    """Up to `count` real survey frames, evenly spread over the flight, decoded before timing."""
    paths = sorted((data / "frames").glob("*.jpg"), key=lambda p: float(p.stem))
    picked = [paths[i] for i in np.linspace(0, len(paths) - 1, min(count, len(paths))).astype(int)]
    frames = [cv2.imread(str(p)) for p in picked]
    return [f for f in frames if f is not None]


def median_ms(frames: list[np.ndarray], passes: int, make_step: Callable[[], Callable[[np.ndarray, float], object]]) -> float:
    """Median wall time of one call per frame, over `passes` passes, each with a fresh step."""
    samples = []
    for _ in range(passes):
        step = make_step()
        for index, frame in enumerate(frames):
            start = time.perf_counter_ns()
            step(frame, float(index))
            samples.append(time.perf_counter_ns() - start)
    return statistics.median(samples) / 1e6


def measure(frames: list[np.ndarray], passes: int) -> tuple[dict[str, float], int]:
    """Median ms per frame of every step, measured on the same frames in one run, and landmarks found."""
    height, width = frames[0].shape[:2]
    centre_bin = LandmarkDetector().grid.bin_rect(1, 1, height, width)
    orb = cv2.ORB_create(500)  # type: ignore[attr-defined]  # present at run time, absent from the stubs
    found = 0

    def detection() -> Callable[[np.ndarray, float], object]:
        detector = LandmarkDetector()

        def step(frame: np.ndarray, t: float) -> object:
            nonlocal found
            landmarks = detector.update(frame, t)
            found += len(landmarks)
            return landmarks

        return step

    figures = {
        "copy": median_ms(frames, passes, lambda: lambda f, t: f.copy()),
        "detection": median_ms(frames, passes, detection),
        "descriptor_bin": median_ms(frames, passes, lambda: lambda f, t: landmark_histogram(f, centre_bin)),
        "descriptor_frame": median_ms(frames, passes, lambda: lambda f, t: colour_histogram(f)),
        "orb": median_ms(
            frames, passes, lambda: lambda f, t: orb.detectAndCompute(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY), None)
        ),
    }
    return figures, found // passes


def print_report(title: str, figures: dict[str, float], landmarks: int) -> bool:
    """Print one table and the three targets; return whether all targets were met."""
    detection, copy, orb = figures["detection"], figures["copy"], figures["orb"]
    rows = [
        ("frame copy (memory floor)", figures["copy"]),
        ("detection: RDE + drop tracking", detection),
        (f"descriptor: {DEFAULT_SCHEME} of the landmark's bin", figures["descriptor_bin"]),
        (f"descriptor: {DEFAULT_SCHEME} of the whole frame", figures["descriptor_frame"]),
        ("ORB 500: grey + detectAndCompute", orb),
    ]
    print(f"\n{title}")
    print(f"  {'step':<44}{'ms/frame':>10}{'x detection':>13}")
    for name, value in rows:
        print(f"  {name:<44}{value:>10.3f}{value / detection:>12.2f}x")
    print(f"  landmarks emitted per pass: {landmarks}")
    checks = [
        (f"detection <= {DETECTION_TARGET_MS} ms", detection <= DETECTION_TARGET_MS, f"{detection:.3f} ms"),
        (f">= {ORB_RATIO_TARGET:g}x cheaper than ORB", orb / detection >= ORB_RATIO_TARGET, f"{orb / detection:.1f}x"),
        (f"within {COPY_RATIO_TARGET:g}x of a copy", detection / copy <= COPY_RATIO_TARGET, f"{detection / copy:.1f}x"),
    ]
    for target, ok, achieved in checks:
        print(f"  target {target:<28} {'met' if ok else 'MISSED':<7} ({achieved})")
    return all(ok for _, ok, _ in checks)


def main(frames: int = 120, passes: int = 3, data: Path | None = SURVEY, seed: int = 7) -> bool:
    """Run the benchmark on synthetic frames (and real ones if `data` exists); True if targets are met."""
    cv2.setNumThreads(1)
    print("Perception benchmark: median ms per frame on one core "
          f"(cv2.setNumThreads(1), OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}), OpenCV {cv2.__version__}")
    synthetic = synthetic_flight(frames, seed)
    ok = print_report(f"synthetic 640x480 flight (seed {seed}, {frames} frames x {passes} passes)", *measure(synthetic, passes))
    del synthetic
    if data is not None and (data / "frames").is_dir():
        real = survey_frames(data, frames)
        if real:
            h, w = real[0].shape[:2]
            ok &= print_report(f"real survey {data.name} ({len(real)} frames {w}x{h} x {passes} passes)", *measure(real, passes))
    else:
        print("\n(real survey not found: synthetic frames only)")
    return ok


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120, help="frames per data set (default 120)")
    parser.add_argument("--passes", type=int, default=3, help="timed passes over the frames (default 3)")
    parser.add_argument("--data", type=Path, default=SURVEY, help="real survey folder (default ../shared/data/phantom3-village)")
    parser.add_argument("--no-real", action="store_true", help="synthetic frames only")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    if args.frames < 1 or args.passes < 1:
        parser.error("--frames and --passes must be at least 1")
    met = main(args.frames, args.passes, None if args.no_real else args.data, args.seed)
    raise SystemExit(0 if met else 1)
