"""Mapping benchmark: descriptor matching against an OpenCV loop, global-map rebuild and incremental add.

Prints (one core, OPENBLAS_NUM_THREADS=1, all in the same run):
- one new descriptor against 10,000 held ones: HeldDescriptors (held rows normalised once, bin-major,
  only the query's used bins read), the plain dense product, and a loop of
  cv2.compareHist(..., HISTCMP_CORREL) over the same pairs; ratios against the loop;
- a full one-shot global-map rebuild for 10, 50 and 200 origins x 100 descriptors (seeded synthetic
  survey: origins on a grid of overlapping 300 m windows, 30% wrong histograms, 0.5 m noise);
- the incremental add of one descriptor at 50 origins (pairs recomputed, then the map rebuilt).
Usage: python -m tools.bench_mapping [--held N] [--origins 10,50,200] [--repeats N]
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drone_agent.mapping.global_map import GlobalMapBuilder, build_global_map  # noqa: E402
from drone_agent.mapping.landmark import MapLandmark  # noqa: E402
from drone_agent.mapping.matching import HeldDescriptors  # noqa: E402
from drone_agent.mapping.synthetic import observe, random_histograms, random_pose, random_world  # noqa: E402
from drone_agent.perception.descriptor import normalised  # noqa: E402

MATCH_RATIO_TARGET = 50.0
PER_ORIGIN = 100
WINDOW_M, SPACING_M = 300.0, 200.0


def median_ms(action: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        action()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def bench_matching(held_count: int, repeats: int, threshold: float = 0.6) -> None:
    rng = np.random.default_rng(1)
    held = random_histograms(rng, held_count)
    query = random_histograms(rng, 1)[0]
    bank = HeldDescriptors()
    bank.add(held)
    held_rows = normalised(held)
    held_float = [row.astype(np.float32) for row in held]
    query_float = query.astype(np.float32)

    def opencv_loop() -> list[int]:
        return [i for i, row in enumerate(held_float)
                if cv2.compareHist(query_float, row, cv2.HISTCMP_CORREL) >= threshold]

    expected = np.array([cv2.compareHist(query_float, row, cv2.HISTCMP_CORREL) for row in held_float])
    if not np.allclose(bank.correlate(query), expected, atol=1e-5):
        raise SystemExit("HeldDescriptors disagrees with cv2.compareHist: benchmark void")
    sparse = median_ms(lambda: bank.matches(query, threshold), repeats * 20)
    dense = median_ms(lambda: np.flatnonzero((normalised(query) @ held_rows.T)[0] >= threshold), repeats * 20)
    slow = median_ms(opencv_loop, repeats)
    verdict = "met" if slow / sparse >= MATCH_RATIO_TARGET else "MISSED"
    print(f"match 1 vs {held_count} descriptors ({np.median(np.count_nonzero(held, axis=1)):.0f} of 512 bins used, "
          f"like the real survey's): HeldDescriptors {sparse:.3f} ms, dense row-major matrix product "
          f"{dense:.3f} ms, cv2.compareHist loop {slow:.2f} ms; ratio {slow / sparse:.0f}x "
          f"(target >= {MATCH_RATIO_TARGET:g}x: {verdict}), dense {slow / dense:.0f}x")


def survey_landmarks(origins: int, seed: int = 7) -> list[MapLandmark]:
    """Origins on a grid of overlapping windows, each seeing PER_ORIGIN places of its window."""
    rng = np.random.default_rng(seed)
    columns = math.ceil(math.sqrt(origins))
    rows = math.ceil(origins / columns)
    extent = (SPACING_M * (rows - 1) + WINDOW_M, SPACING_M * (columns - 1) + WINDOW_M)
    density = 1.6 * PER_ORIGIN / WINDOW_M ** 2
    world = random_world(rng, int(density * extent[0] * extent[1]), extent)
    landmarks: list[MapLandmark] = []
    for k in range(origins):
        low = np.array([SPACING_M * (k // columns), SPACING_M * (k % columns)])
        inside = np.nonzero(np.all((world.positions[:, :2] >= low) & (world.positions[:, :2] < low + WINDOW_M),
                                   axis=1))[0]
        seen = np.sort(rng.choice(inside, size=min(PER_ORIGIN, inside.size), replace=False))
        landmarks += observe(world, f"o{k:03d}", seen, random_pose(rng, 500.0), rng, 0.5, 0.3)
    return landmarks


def bench_rebuild(origin_counts: list[int]) -> None:
    for count in origin_counts:
        landmarks = survey_landmarks(count)
        start = time.perf_counter()
        global_map = build_global_map(landmarks)
        elapsed = time.perf_counter() - start
        accepted = sum(stats.accepted for stats in global_map.pairs.values())
        components = len({frame.root for frame in global_map.frames.values()})
        print(f"full rebuild, {count} origins x {PER_ORIGIN} descriptors ({len(landmarks)}): {elapsed:.2f} s, "
              f"{len(global_map.pairs)} pairs ({accepted} accepted), {components} component(s), "
              f"{len(global_map.landmarks)} fused landmarks, hash {global_map.digest}")


def bench_incremental(origins: int, repeats: int) -> None:
    landmarks = survey_landmarks(origins)
    builder = GlobalMapBuilder()
    builder.add(landmarks)
    start = time.perf_counter()
    builder.build()
    full = time.perf_counter() - start
    rng = np.random.default_rng(3)
    template = landmarks[len(landmarks) // 2]
    times = []
    for k in range(repeats):
        fresh = MapLandmark(template.origin, 10_000 + k, template.position + rng.normal(0, 1, 3),
                            random_histograms(rng, 1)[0])
        start = time.perf_counter()
        builder.add([fresh])
        builder.build()
        times.append(time.perf_counter() - start)
    incremental = statistics.median(times)
    print(f"incremental add of 1 descriptor at {origins} origins: {incremental * 1e3:.0f} ms "
          f"({builder.pairs_recomputed} pairs recomputed) vs full build {full:.2f} s: "
          f"{full / incremental:.0f}x faster")


def main(held: int, origin_counts: list[int], repeats: int) -> None:
    cv2.setNumThreads(1)
    bench_matching(held, repeats)
    bench_rebuild(origin_counts)
    bench_incremental(50, repeats)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--held", type=int, default=10_000)
    parser.add_argument("--origins", default="10,50,200")
    parser.add_argument("--repeats", type=int, default=5)
    arguments = parser.parse_args()
    main(arguments.held, [int(v) for v in arguments.origins.split(",")], arguments.repeats)
