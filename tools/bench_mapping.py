"""Mapping benchmark: descriptor matching against an OpenCV loop, global-map rebuild and incremental add.

Prints (one core, OPENBLAS_NUM_THREADS=1, all in the same run):
- pairwise alignment per pair (robust_align on every pair's candidates, the agent's settings) against
  the previous implementation, kept below only as this baseline; the two must decide alike (reasons,
  inlier masks, transforms): the swarm case's pairs, or those of a pickled list of MapLandmark given
  with --pairs-from (e.g. landmarks collected from a 50-drone simulation);
- the swarm case (--swarm 50x40): one full build against the per-pair baseline (each pair its own
  correlation product and RANSAC), and the incremental rebuild after one new descriptor;
- the agent's rebuild (hint mode, its settings) after one new descriptor per origin, on the swarm case
  or the --pairs-from set: candidate cache (only new rows correlated) against whole blocks re-correlated
  for every changed pair (GlobalMapBuilder(whole_blocks=True), the baseline), both checked to give the
  same map;
- one new descriptor against 10,000 held ones: HeldDescriptors (held rows normalised once, bin-major,
  only the query's used bins read), the plain dense product, and a loop of
  cv2.compareHist(..., HISTCMP_CORREL) over the same pairs; ratios against the loop;
- a full one-shot global-map rebuild for 10, 50 and 200 origins x 100 descriptors (seeded synthetic
  survey: origins on a grid of overlapping 300 m windows, 30% wrong histograms, 0.5 m noise);
- the incremental add of one descriptor at 50 origins (pairs recomputed, then the map rebuilt).
Usage: python -m tools.bench_mapping [--held N] [--origins 10,50,200] [--repeats N] [--swarm 50x40]
                                     [--pairs-from LANDMARKS.pkl]
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import itertools
import math
import pickle
import statistics
import time
from collections.abc import Callable

import cv2
import numpy as np

from drone_agent.mapping.alignment import Model, fit_rigid_batch
from drone_agent.mapping.correlation import correlations
from drone_agent.mapping.global_map import (
    GlobalMapBuilder,
    OriginSet,
    align_pair,
    build_global_map,
    pair_seed,
)
from drone_agent.mapping.landmark import MapLandmark
from drone_agent.mapping.matching import HeldDescriptors, candidates_from_scores
from drone_agent.mapping.params import MappingParams
from drone_agent.mapping.ransac import (
    ACCEPTED,
    DEGENERATE,
    ILL_CONDITIONED,
    NOT_SIGNIFICANT,
    TOO_FEW_CANDIDATES,
    TOO_FEW_INLIERS,
    AlignmentResult,
    robust_align,
    yaw_sigma_deg,
)
from drone_agent.mapping.synthetic import (
    observe,
    random_histograms,
    random_pose,
    random_world,
)
from drone_agent.mapping.transform import RigidTransform
from drone_agent.perception.similarity import normalised
from drone_agent.runtime.config import MappingSection
from drone_agent.runtime.map_service import mapping_params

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


# The previous pairwise alignment (robust_align as of commit b93fb39), kept only as the baseline the
# pairwise figure is measured against: general 3x3 residual planes, libm hypot distances, a four-key
# lexsort, an (n, n, 2) gap array and a per-term lgamma loop.

def baseline_centred(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centroid = points.mean(axis=-2, keepdims=True)
    return points - centroid, centroid[..., 0, :]


def baseline_fit_yaw(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ca, mean_a = baseline_centred(a)
    cb, mean_b = baseline_centred(b)
    cross = np.sum(ca[..., 0] * cb[..., 1] - ca[..., 1] * cb[..., 0], axis=-1)
    dot = np.sum(ca[..., 0] * cb[..., 0] + ca[..., 1] * cb[..., 1], axis=-1)
    yaw = np.arctan2(cross, dot)
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = np.zeros(yaw.shape + (3, 3))
    rotation[..., 0, 0], rotation[..., 0, 1] = c, -s
    rotation[..., 1, 0], rotation[..., 1, 1] = s, c
    rotation[..., 2, 2] = 1.0
    return rotation, mean_b - np.einsum("hij,hj->hi", rotation, mean_a)


def baseline_fit(model: Model, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return baseline_fit_yaw(a, b) if model is Model.YAW4 else fit_rigid_batch(a, b)


def baseline_spread(model: Model, points: np.ndarray) -> np.ndarray:
    centred, _ = baseline_centred(points)
    if model is Model.YAW4:
        return np.asarray(np.sqrt(np.mean(np.sum(centred[..., :2] ** 2, axis=-1), axis=-1)))
    return np.asarray(np.linalg.svd(centred, compute_uv=False)[..., 1] / np.sqrt(points.shape[-2]))


def baseline_residuals(rotation: np.ndarray, translation: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    total = np.zeros((rotation.shape[0], a.shape[0]))
    for i in range(3):
        axis = translation[:, i, None] - b[None, :, i]
        for j in range(3):
            axis = axis + rotation[:, i, j, None] * a[None, :, j]
        total += axis * axis
    return np.asarray(np.sqrt(total))


def baseline_false_alarms(candidates: int, inliers: int, sample: int, chance: float) -> float:
    trials, needed = candidates - sample, inliers - sample
    if needed <= 0 or chance >= 1.0:
        return float(math.comb(candidates, sample))
    log_p, log_q = math.log(chance), math.log1p(-chance)
    terms = [math.lgamma(trials + 1) - math.lgamma(i + 1) - math.lgamma(trials - i + 1) + i * log_p
             + (trials - i) * log_q for i in range(needed, min(trials, needed + 400) + 1)]
    peak = max(terms)
    return math.comb(candidates, sample) * math.exp(peak + math.log(sum(math.exp(t - peak) for t in terms)))


def baseline_distinct_rows(points: np.ndarray) -> np.ndarray:
    rows = np.ascontiguousarray(points)
    if rows.shape[0] == 0:
        return rows
    keys = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    _, first = np.unique(keys, return_index=True)
    return rows[np.sort(first)]


def baseline_chance(points_b: np.ndarray, threshold: float) -> float:
    extent = np.ptp(points_b[:, :2], axis=0)
    disc = math.pi * threshold ** 2
    uniform = min(1.0, disc / max(float(extent[0] * extent[1]), disc))
    distinct = baseline_distinct_rows(points_b[:, :2])
    if distinct.shape[0] < 2:
        return uniform
    gaps = np.sqrt(np.sum((distinct[:, None, :] - distinct[None, :, :]) ** 2, axis=-1))
    close = (np.count_nonzero(gaps < threshold) - distinct.shape[0]) / (distinct.shape[0] * (distinct.shape[0] - 1))
    return max(uniform, float(close))


def baseline_distances(points: np.ndarray) -> np.ndarray:
    north = points[:, 0].astype(np.float32)
    east = points[:, 1].astype(np.float32)
    return np.asarray(np.hypot(np.subtract.outer(north, north), np.subtract.outer(east, east)))


def baseline_verified_pairs(a: np.ndarray, b: np.ndarray, params: MappingParams) -> np.ndarray | None:
    dist_a, dist_b = baseline_distances(a), baseline_distances(b)
    spread = np.minimum(dist_a, dist_b) >= 2.0 * params.min_spread_m
    if not np.any(spread):
        return None
    dist_a -= dist_b
    consistent = spread & (np.abs(dist_a) <= 2.0 * params.inlier_threshold_m)
    degree = consistent.sum(axis=1)
    first, second = np.nonzero(np.triu(consistent, k=1))
    low, high = np.minimum(degree[first], degree[second]), np.maximum(degree[first], degree[second])
    order = np.lexsort((second, first, -high, -low))[: params.iterations]
    return np.column_stack([first[order], second[order]]).astype(np.int64)


def baseline_samples(n: int, size: int, iterations: int, rng: np.random.Generator) -> np.ndarray:
    if math.comb(n, size) <= iterations:
        return np.array(list(itertools.combinations(range(n), size)), dtype=np.int64)
    return np.argsort(rng.random((iterations, n)), axis=1)[:, :size]


def baseline_rejected(reason: str, candidates: int, inliers: int = 0, rms: float = math.nan,
                      alarms: float = math.nan, mask: np.ndarray | None = None) -> AlignmentResult:
    kept = np.zeros(candidates, dtype=bool) if mask is None else mask
    return AlignmentResult(False, reason, candidates, inliers, rms, None, kept, alarms)


def baseline_robust_align(points_a: np.ndarray, points_b: np.ndarray, params: MappingParams,
                          rng: np.random.Generator) -> AlignmentResult:
    """robust_align as it was: every hypothesis' residual plane in full, then the same tests."""
    a, b = np.asarray(points_a, dtype=np.float64), np.asarray(points_b, dtype=np.float64)
    n = a.shape[0]
    model, threshold = params.model, params.inlier_threshold_m
    if n < max(params.min_inliers, model.minimal_sample):
        return baseline_rejected(TOO_FEW_CANDIDATES, n)
    if model is Model.YAW4:
        samples = baseline_verified_pairs(a, b, params)
        if samples is None:
            return baseline_rejected(DEGENERATE, n)
        if samples.shape[0] == 0:
            return baseline_rejected(TOO_FEW_INLIERS, n)
    else:
        samples = baseline_samples(n, model.minimal_sample, params.iterations, rng)
    sample_a, sample_b = a[samples], b[samples]
    usable = ((baseline_spread(model, sample_a) >= params.min_spread_m)
              & (baseline_spread(model, sample_b) >= params.min_spread_m))
    if not np.any(usable):
        return baseline_rejected(DEGENERATE, n)
    rotation, translation = baseline_fit(model, sample_a[usable], sample_b[usable])
    residuals = baseline_residuals(rotation, translation, a, b)
    counts = np.sum(residuals < threshold, axis=1)
    cost = np.sum(np.minimum(residuals, threshold), axis=1)
    inliers = residuals[int(np.lexsort((cost, -counts))[0])] < threshold
    if np.count_nonzero(inliers) < model.minimal_sample:
        return baseline_rejected(TOO_FEW_INLIERS, n, int(np.count_nonzero(inliers)))
    for _ in range(params.refinements):
        rotation, translation = baseline_fit(model, a[inliers][None], b[inliers][None])
        refit = baseline_residuals(rotation, translation, a, b)[0] < threshold
        if np.array_equal(refit, inliers) or np.count_nonzero(refit) < model.minimal_sample:
            break
        inliers = refit
    rotation, translation = baseline_fit(model, a[inliers][None], b[inliers][None])
    distances = baseline_residuals(rotation, translation, a, b)[0]
    inliers = distances < threshold
    support = min(baseline_distinct_rows(a[inliers]).shape[0], baseline_distinct_rows(b[inliers]).shape[0])
    rms = float(np.sqrt(np.mean(distances[inliers] ** 2))) if support else math.nan
    alarms = baseline_false_alarms(n, support, model.minimal_sample, baseline_chance(b, threshold))
    if support < params.min_inliers:
        return baseline_rejected(TOO_FEW_INLIERS, n, support, rms, alarms, inliers)
    spread_b = baseline_spread(model, b[inliers][None])[0]
    if baseline_spread(model, a[inliers][None])[0] < params.min_spread_m or spread_b < params.min_spread_m:
        return baseline_rejected(DEGENERATE, n, support, rms, alarms, inliers)
    if alarms > params.max_false_alarms:
        return baseline_rejected(NOT_SIGNIFICANT, n, support, rms, alarms, inliers)
    if yaw_sigma_deg(rms, spread_b, support) > params.max_yaw_sigma_deg:
        return baseline_rejected(ILL_CONDITIONED, n, support, rms, alarms, inliers)
    transform = RigidTransform(rotation[0], translation[0])
    return AlignmentResult(True, ACCEPTED, n, support, rms, transform, inliers, alarms)


def same_decision(old: AlignmentResult, new: AlignmentResult) -> bool:
    """Same reason, support and inlier mask, and transforms (when any) within 1e-9."""
    if (old.reason, old.inliers) != (new.reason, new.inliers) or not np.array_equal(old.inlier_mask, new.inlier_mask):
        return False
    if old.transform is None or new.transform is None:
        return old.transform is None and new.transform is None
    return bool(np.allclose(old.transform.rotation, new.transform.rotation, rtol=0.0, atol=1e-9)
                and np.allclose(old.transform.translation, new.transform.translation, rtol=0.0, atol=1e-9))


def pair_inputs(landmarks: list[MapLandmark], params: MappingParams) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Every pair's candidate positions (a's, b's) and RANSAC seed, exactly as the global map builds them."""
    sets = {name: OriginSet.of(name, [lm for lm in landmarks if lm.origin == name], params.max_landmarks_per_origin)
            for name in sorted({lm.origin for lm in landmarks})}
    names = sorted(sets)
    inputs = []
    for i, first in enumerate(names):
        for second in names[i + 1:]:
            scores = correlations(sets[first].rows, sets[second].rows)
            found = candidates_from_scores(scores, params.min_correlation, params.top_k, params.mutual)
            inputs.append((sets[first].positions[found.index_a], sets[second].positions[found.index_b],
                           pair_seed(first, second)))
    return inputs


def load_landmarks(path: str) -> list[MapLandmark]:
    """A pickled list of MapLandmark (a file of your own: unpickling runs code); anything else exits."""
    try:
        with open(path, "rb") as stream:
            landmarks = pickle.load(stream)
    except (OSError, pickle.UnpicklingError, EOFError) as error:
        raise SystemExit(f"--pairs-from {path}: cannot read a pickle ({error})") from None
    if not isinstance(landmarks, list) or not all(isinstance(lm, MapLandmark) for lm in landmarks):
        raise SystemExit(f"--pairs-from {path}: expected a pickled list of MapLandmark")
    return landmarks


def bench_pairwise(landmarks: list[MapLandmark], source: str, repeats: int) -> None:
    """robust_align against the baseline on every pair, interleaved so both see the same load."""
    params = mapping_params(MappingSection())
    inputs = pair_inputs(landmarks, params)
    if not inputs:
        print(f"pairwise alignment: {source} holds fewer than two origins, no pair to time")
        return
    old_best = [math.inf] * len(inputs)
    new_best = [math.inf] * len(inputs)
    agreed = 0
    for repeat in range(repeats):
        for k, (a, b, seed) in enumerate(inputs):
            start = time.perf_counter()
            old = baseline_robust_align(a, b, params, np.random.default_rng(seed))
            middle = time.perf_counter()
            new = robust_align(a, b, params, np.random.default_rng(seed))
            old_best[k] = min(old_best[k], middle - start)
            new_best[k] = min(new_best[k], time.perf_counter() - middle)
            agreed += repeat == 0 and same_decision(old, new)
    old_ms, new_ms = 1e3 * sum(old_best) / len(inputs), 1e3 * sum(new_best) / len(inputs)
    print(f"pairwise alignment, {len(inputs)} pairs of {source}: {new_ms:.2f} ms per pair vs the previous "
          f"implementation {old_ms:.2f} ms: {old_ms / new_ms:.1f}x; same decisions in {agreed} of {len(inputs)}")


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


def bench_cached_rebuild(landmarks: list[MapLandmark], source: str, repeats: int) -> None:
    """The agent's rebuild after one new descriptor per origin (its settings, hint mode as the smallest
    origin): the candidate cache against whole blocks, CPU time of each build, interleaved."""
    params = mapping_params(MappingSection())
    by_origin: dict[str, list[MapLandmark]] = {}
    for landmark in sorted(landmarks, key=lambda lm: (lm.origin, lm.seq)):
        by_origin.setdefault(landmark.origin, []).append(landmark)
    steps = max(1, repeats)
    if len(by_origin) < 2 or min(len(held) for held in by_origin.values()) <= steps:
        print(f"cached rebuild: {source} needs two origins with more than {steps} descriptors each")
        return
    searcher = min(by_origin)
    builders = {name: GlobalMapBuilder(params, searcher=searcher, whole_blocks=name == "whole")
                for name in ("cache", "whole")}
    for builder in builders.values():
        builder.add(lm for held in by_origin.values() for lm in held[:-steps])
        builder.build()
    spent: dict[str, list[float]] = {name: [] for name in builders}
    agreed = 0
    for step in range(steps, 0, -1):
        maps = {}
        for name, builder in builders.items():
            builder.add([held[-step] for held in by_origin.values()])
            start = time.process_time()
            maps[name] = builder.build()
            spent[name].append((time.process_time() - start) * 1e3)
        agreed += maps["cache"].canonical == maps["whole"].canonical
    cache, whole = statistics.median(spent["cache"]), statistics.median(spent["whole"])
    print(f"cached rebuild after 1 new descriptor per origin, {len(by_origin)} origins ({len(landmarks)} descriptors) "
          f"of {source}, hint mode as {searcher}: {cache:.0f} ms CPU vs whole blocks {whole:.0f} ms: "
          f"{whole / cache:.1f}x ({builders['cache'].pairs_recomputed} pairs re-matched, "
          f"{builders['cache'].pairs_realigned} re-RANSAC'd); same map in {agreed} of {steps} builds")


def main(held: int, origin_counts: list[int], repeats: int, swarm: tuple[int, int], pairs_from: str | None) -> None:
    cv2.setNumThreads(1)
    if pairs_from is None:
        landmarks, source = survey_landmarks(swarm[0], per_origin=swarm[1]), f"the swarm case {swarm[0]}x{swarm[1]}"
    else:
        landmarks, source = load_landmarks(pairs_from), pairs_from
    bench_pairwise(landmarks, source, repeats)
    bench_cached_rebuild(landmarks, source, repeats)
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
    parser.add_argument("--pairs-from", help="pickled list of MapLandmark whose pairs the pairwise figure uses")
    arguments = parser.parse_args()
    swarm_origins, _, swarm_each = arguments.swarm.partition("x")
    main(arguments.held, [int(v) for v in arguments.origins.split(",")], arguments.repeats,
         (int(swarm_origins), int(swarm_each)), arguments.pairs_from)
