"""Mapping benchmark: descriptor matching against an OpenCV loop, global-map rebuild and incremental add.

Prints (one core, OPENBLAS_NUM_THREADS=1, all in the same run):
- the swarm case (--swarm 50x40): one full build against the per-pair baseline (each pair its own
  correlation product and RANSAC), and the incremental rebuild after one new descriptor;
- one new descriptor against 10,000 held ones: HeldDescriptors (held rows normalised once, bin-major,
  only the query's used bins read), the plain dense product, and a loop of
  cv2.compareHist(..., HISTCMP_CORREL) over the same pairs; ratios against the loop;
- a full one-shot global-map rebuild for 10, 50 and 200 origins x 100 descriptors (seeded synthetic
  survey: origins on a grid of overlapping 300 m windows, 30% wrong histograms, 0.5 m noise);
- the incremental add of one descriptor at 50 origins (pairs recomputed, then the map rebuilt).
Usage: python -m tools.bench_mapping [--held N] [--origins 10,50,200] [--repeats N] [--swarm 50x40]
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

from drone_agent.mapping.global_map import GlobalMapBuilder, OriginSet, align_pair, build_global_map  # noqa: E402
from drone_agent.mapping.landmark import MapLandmark  # noqa: E402
from drone_agent.mapping.matching import HeldDescriptors  # noqa: E402
from drone_agent.runtime.config import MappingSection  # noqa: E402
from drone_agent.runtime.map_service import mapping_params  # noqa: E402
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


def survey_landmarks(origins: int, seed: int = 7, per_origin: int = PER_ORIGIN) -> list[MapLandmark]:
    """Origins on a grid of overlapping windows, each seeing `per_origin` places of its window."""
    rng = np.random.default_rng(seed)
    columns = math.ceil(math.sqrt(origins))
    rows = math.ceil(origins / columns)
    extent = (SPACING_M * (rows - 1) + WINDOW_M, SPACING_M * (columns - 1) + WINDOW_M)
    density = 1.6 * per_origin / WINDOW_M ** 2
    world = random_world(rng, int(density * extent[0] * extent[1]), extent)
    landmarks: list[MapLandmark] = []
    for k in range(origins):
        low = np.array([SPACING_M * (k // columns), SPACING_M * (k % columns)])
        inside = np.nonzero(np.all((world.positions[:, :2] >= low) & (world.positions[:, :2] < low + WINDOW_M),
                                   axis=1))[0]
        seen = np.sort(rng.choice(inside, size=min(per_origin, inside.size), replace=False))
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


def bench_swarm(origins: int, per_origin: int, repeats: int) -> None:
    """The swarm case with the agent's mapping settings: every agent rebuilds origins x per_origin itself.
    Baseline in the same run: every pair matched with its own correlation product and RANSAC'd."""
    landmarks = survey_landmarks(origins, per_origin=per_origin)
    params = mapping_params(MappingSection())  # what the agent uses
    sets = {name: OriginSet.of(name, [lm for lm in landmarks if lm.origin == name])
            for name in sorted({lm.origin for lm in landmarks})}
    names = sorted(sets)
    per_pair = median_ms(lambda: [align_pair(sets[a], sets[b], params) for i, a in enumerate(names)
                                  for b in names[i + 1:]], max(1, repeats // 2))
    full = median_ms(lambda: build_global_map(landmarks, params), repeats)
    builder = GlobalMapBuilder(params)
    builder.add(landmarks)
    built = builder.build()
    rng = np.random.default_rng(5)
    times, realigned = [], []
    for k in range(repeats * 4):
        template = landmarks[int(rng.integers(len(landmarks)))]
        fresh = MapLandmark(template.origin, 10_000 + k, template.position + rng.normal(0, 0.5, 3),
                            random_histograms(rng, 1)[0])
        start = time.perf_counter()
        builder.add([fresh])
        builder.build()
        times.append((time.perf_counter() - start) * 1e3)
        realigned.append(builder.pairs_realigned)
    incremental = statistics.median(times)
    components = len({frame.root for frame in built.frames.values()})
    print(f"swarm case {origins} origins x {per_origin} descriptors: full build {full:.0f} ms vs the per-pair "
          f"baseline (matching + RANSAC only) {per_pair:.0f} ms: {per_pair / full:.1f}x; "
          f"{sum(s.accepted for s in built.pairs.values())} pairs accepted, {components} component(s)")
    print(f"swarm case incremental add of 1 descriptor: {incremental:.1f} ms median "
          f"({builder.pairs_recomputed} pairs re-matched, median {statistics.median(realigned):.0f} re-RANSAC'd) "
          f"vs full build {full:.0f} ms: {full / incremental:.0f}x faster")


def main(held: int, origin_counts: list[int], repeats: int, swarm: tuple[int, int]) -> None:
    cv2.setNumThreads(1)
    bench_swarm(*swarm, repeats)
    bench_matching(held, repeats)
    bench_rebuild(origin_counts)
    bench_incremental(50, repeats)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--held", type=int, default=10_000)
    parser.add_argument("--origins", default="10,50,200")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--swarm", default="50x40", help="origins x descriptors of the swarm case")
    arguments = parser.parse_args()
    swarm_origins, _, swarm_each = arguments.swarm.partition("x")
    main(arguments.held, [int(v) for v in arguments.origins.split(",")], arguments.repeats,
         (int(swarm_origins), int(swarm_each)))
