"""The global map: known frames recovered, chains placed through peers, one hash for one set."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from collections.abc import Sequence

import numpy as np
import pytest

from drone_agent.mapping.global_map import GlobalMap, GlobalMapBuilder, build_global_map
from drone_agent.mapping.landmark import HISTOGRAM_BINS, MapLandmark
from drone_agent.mapping.params import MappingParams
from drone_agent.mapping.synthetic import World, observe, random_pose, random_world
from drone_agent.mapping.transform import RigidTransform


def frame_error(found: RigidTransform, truth: RigidTransform, probe: np.ndarray) -> tuple[float, float]:
    """Rotation error in degrees and worst displacement of the probe points in metres."""
    return (math.degrees(found.rotation_angle_to(truth)),
            float(np.max(np.linalg.norm(found.apply(probe) - truth.apply(probe), axis=1))))


def strip_scene(seed: int, windows: Sequence[tuple[float, float]], noise_m: float = 0.0,
                wrong: float = 0.3) -> tuple[World, dict[str, RigidTransform], list[MapLandmark]]:
    """Origins o0, o1, ... each seeing every place whose north coordinate lies in its window."""
    rng = np.random.default_rng(seed)
    world = random_world(rng, 300, (1000.0, 250.0))
    truths: dict[str, RigidTransform] = {}
    landmarks: list[MapLandmark] = []
    for k, (low, high) in enumerate(windows):
        name = f"o{k}"
        truths[name] = random_pose(rng, 300.0)
        inside = np.nonzero((world.positions[:, 0] >= low) & (world.positions[:, 0] < high))[0]
        landmarks += observe(world, name, inside, truths[name], rng, noise_m, wrong)
    return world, truths, landmarks


def root_from(truths: dict[str, RigidTransform], root: str, origin: str) -> RigidTransform:
    """root_from_origin implied by the origin_from_world truths."""
    return truths[root].compose(truths[origin].inverse())


def test_pair_with_60_percent_wrong_matches_is_recovered_within_half_degree_and_20cm() -> None:
    rng = np.random.default_rng(5)
    world = random_world(rng, 200, (300.0, 300.0))
    truth_a, truth_b = random_pose(rng, 300.0), random_pose(rng, 300.0)
    landmarks = (observe(world, "a", range(100), truth_a, rng)
                 + observe(world, "b", range(100), truth_b, rng, wrong_fraction=0.6))
    global_map = build_global_map(landmarks)
    stats = global_map.pairs[("a", "b")]
    assert stats.accepted and stats.b_from_a is not None
    assert stats.candidates == 100 and stats.inliers == 40
    angle, offset = frame_error(stats.b_from_a, truth_b.compose(truth_a.inverse()), world.positions)
    assert angle <= 0.5 and offset <= 0.2
    assert global_map.frames["b"].root == "a"
    shared = [lm for lm in global_map.landmarks if len(lm.sources) == 2]
    assert len(shared) == 40 and all({o for o, _ in lm.sources} == {"a", "b"} for lm in shared)
    assert len(global_map.landmarks) == 200 - 40


def test_chain_places_c_through_b_when_a_and_c_share_nothing() -> None:
    _, truths, landmarks = strip_scene(7, [(0, 380), (300, 700), (620, 1000)])
    global_map = build_global_map(landmarks)
    assert global_map.pairs[("o0", "o2")].candidates == 0
    assert not global_map.pairs[("o0", "o2")].accepted
    assert global_map.pairs[("o0", "o1")].accepted and global_map.pairs[("o1", "o2")].accepted
    frame = global_map.frames["o2"]
    assert frame.root == "o0" and frame.parent == "o1"
    probe = np.array([[x, y, 0.0] for x in (0.0, 500.0, 1000.0) for y in (0.0, 250.0)])
    angle, offset = frame_error(frame.root_from_origin, root_from(truths, "o0", "o2"),
                                truths["o2"].apply(probe))
    assert angle <= 0.5 and offset <= 0.2


def test_unlinked_origin_stays_in_its_own_frame() -> None:
    _, _, landmarks = strip_scene(8, [(0, 400), (300, 700), (800, 1000)])
    global_map = build_global_map(landmarks)
    assert global_map.frames["o1"].root == "o0"
    assert global_map.frames["o2"].root == "o2"
    assert all(lm.frame == "o2" for lm in global_map.landmarks if lm.sources[0][0] == "o2")


def random_chunks(rng: np.random.Generator, items: list[MapLandmark]) -> list[list[MapLandmark]]:
    order = rng.permutation(len(items))
    cuts = np.sort(rng.choice(np.arange(1, len(items)), size=3, replace=False))
    return [[items[i] for i in part] for part in np.split(order, cuts)]


def test_twenty_arrival_orders_give_one_hash_one_shot_and_incremental() -> None:
    windows = [(0, 300), (200, 500), (400, 700), (100, 400)]
    _, _, landmarks = strip_scene(11, windows, noise_m=0.5, wrong=0.4)
    reference = build_global_map(landmarks)
    assert sum(s.accepted for s in reference.pairs.values()) >= 4
    assert len({f.root for f in reference.frames.values()}) == 1
    rng = np.random.default_rng(12)
    for _ in range(20):
        shuffled = [landmarks[i] for i in rng.permutation(len(landmarks))]
        one_shot = build_global_map(shuffled)
        builder = GlobalMapBuilder()
        for chunk in random_chunks(rng, shuffled):
            builder.add(chunk)
            builder.build()
        incremental = builder.build()
        assert one_shot.digest == incremental.digest == reference.digest
        assert one_shot.canonical == incremental.canonical == reference.canonical


def test_incremental_add_recomputes_only_pairs_touching_the_changed_origin() -> None:
    windows = [(0, 300), (200, 500), (400, 700), (600, 900), (750, 1000)]
    _, _, landmarks = strip_scene(13, windows)
    late = [lm for lm in landmarks if lm.origin == "o2" and lm.seq == 20]
    builder = GlobalMapBuilder()
    builder.add([lm for lm in landmarks if lm not in late])
    before = builder.build()
    assert builder.pairs_recomputed == 10
    assert builder.add(late) == 1
    after = builder.build()
    assert builder.pairs_recomputed == 4
    assert after.digest != before.digest
    assert after.canonical == build_global_map(landmarks).canonical
    assert builder.add(late) == 0 and builder.duplicates == 1
    assert builder.build() is after


def test_hash_ignores_float_noise_below_rounding() -> None:
    _, _, landmarks = strip_scene(14, [(0, 400), (300, 700)])
    nudged = [MapLandmark(lm.origin, lm.seq, lm.position + 1e-9, lm.histogram) for lm in landmarks]
    assert build_global_map(nudged).digest == build_global_map(landmarks).digest


def test_conflicting_records_are_counted_and_resolved_independently_of_order() -> None:
    _, _, landmarks = strip_scene(15, [(0, 400), (300, 700)])
    original = landmarks[3]
    forged = MapLandmark(original.origin, original.seq, original.position + 40.0, original.histogram)
    maps: list[GlobalMap] = []
    for first, second in ((original, forged), (forged, original)):
        builder = GlobalMapBuilder()
        builder.add(landmarks[:3] + [first] + landmarks[4:])
        builder.add([second])
        assert builder.conflicts == 1
        maps.append(builder.build())
    assert maps[0].digest == maps[1].digest


def test_repeats_and_conflicts_within_one_batch_count_as_across_batches() -> None:
    _, _, landmarks = strip_scene(15, [(0, 400), (300, 700)])
    original = landmarks[3]
    forged = MapLandmark(original.origin, original.seq, original.position + 40.0, original.histogram)
    winner, loser = sorted((original, forged), key=lambda lm: lm.position.tobytes() + lm.histogram.tobytes())
    arrivals = [loser, loser, winner, winner]  # new, a repeat, a conflict the winner takes, a repeat of it
    at_once, one_by_one = GlobalMapBuilder(), GlobalMapBuilder()
    assert at_once.add(landmarks[:3] + arrivals + landmarks[4:]) == len(landmarks)
    added = one_by_one.add(landmarks[:3] + landmarks[4:]) + sum(one_by_one.add([lm]) for lm in arrivals)
    assert added == len(landmarks)
    for builder in (at_once, one_by_one):
        assert (builder.duplicates, builder.conflicts) == (2, 1)
    assert at_once.build().digest == one_by_one.build().digest


def columns_of(landmarks: Sequence[MapLandmark]) -> tuple[list[str], list[int], np.ndarray, np.ndarray]:
    return ([lm.origin for lm in landmarks], [lm.seq for lm in landmarks],
            np.array([lm.position for lm in landmarks]).reshape(-1, 3),
            np.array([lm.histogram for lm in landmarks], dtype=np.uint8).reshape(-1, HISTOGRAM_BINS))


def test_columns_build_what_landmarks_build_with_the_same_repeats_and_conflicts() -> None:
    _, _, landmarks = strip_scene(15, [(0, 400), (300, 700)])
    original = landmarks[3]
    forged = MapLandmark(original.origin, original.seq, original.position + 40.0, original.histogram)
    arrivals = [landmarks[:3] + [forged, forged] + landmarks[4:20], landmarks[20:] + [original, landmarks[7]]]
    objects, columns = GlobalMapBuilder(), GlobalMapBuilder()
    for batch in arrivals:
        assert columns.add_columns(*columns_of(batch)) == objects.add(batch)
        assert columns.build().canonical == objects.build().canonical
    assert (columns.duplicates, columns.conflicts) == (objects.duplicates, objects.conflicts) == (2, 1)
    winner = min((original, forged), key=lambda lm: lm.position.tobytes() + lm.histogram.tobytes())
    assert columns.build().digest == build_global_map(landmarks[:3] + [winner] + landmarks[4:]).digest


@pytest.mark.parametrize("bad", ["origin", "seq", "position", "histogram"])
def test_a_bad_row_among_columns_is_named_and_nothing_of_its_batch_is_held(bad: str) -> None:
    _, _, landmarks = strip_scene(16, [(0, 400)])
    origins, seqs, positions, histograms = columns_of(landmarks)
    if bad == "origin":
        origins[5] = "Not An Id"
    elif bad == "seq":
        seqs[5] = -1
    elif bad == "position":
        positions[5, 1] = math.nan
    else:
        histograms = histograms[:, :256]
    builder = GlobalMapBuilder()
    with pytest.raises(ValueError, match=bad):
        builder.add_columns(origins, seqs, positions, histograms)
    assert builder.build().landmarks == []


def test_wrong_input_types_are_refused() -> None:
    with pytest.raises(TypeError):
        GlobalMapBuilder().add([("a", 1)])  # type: ignore[list-item]


def test_empty_and_single_origin_sets_build() -> None:
    assert build_global_map([]).landmarks == []
    _, _, landmarks = strip_scene(16, [(0, 400)])
    solo = build_global_map(landmarks)
    assert solo.frames["o0"].root == "o0" and solo.pairs == {}
    assert len(solo.landmarks) == len(landmarks) and all(len(lm.sources) == 1 for lm in solo.landmarks)


DIGEST_SCRIPT = """
import sys
import numpy as np
from drone_agent.mapping import build_global_map
from drone_agent.mapping.synthetic import observe, random_pose, random_world
rng = np.random.default_rng(21)
world = random_world(rng, 200, (600.0, 250.0))
landmarks = []
for k, low in enumerate((0.0, 200.0, 350.0)):
    seen = np.nonzero((world.positions[:, 0] >= low) & (world.positions[:, 0] < low + 250.0))[0]
    landmarks += observe(world, f"d{k}", seen, random_pose(rng, 300.0), rng, 0.5, 0.3)
order = np.random.default_rng(int(sys.argv[1])).permutation(len(landmarks))
print(build_global_map([landmarks[i] for i in order]).digest)
"""


def test_two_processes_with_different_hash_seeds_and_blas_threads_agree() -> None:
    """Two drones are two processes: salted str hashes and BLAS threading must not reach the digest."""
    digests = set()
    for seed, threads in (("1", "1"), ("2", "2")):
        env = {**os.environ, "PYTHONHASHSEED": seed, "OPENBLAS_NUM_THREADS": threads}
        done = subprocess.run([sys.executable, "-c", DIGEST_SCRIPT, seed], env=env, capture_output=True,
                              text=True, timeout=120, check=True)
        digests.add(done.stdout.strip())
    assert len(digests) == 1 and len(digests.pop()) == 16


def test_an_origin_over_the_cap_only_contributes_its_lowest_seqs() -> None:
    _, _, landmarks = strip_scene(17, [(0, 400), (300, 700)])
    params = MappingParams(max_landmarks_per_origin=30)
    builder = GlobalMapBuilder(params)
    builder.add(landmarks)
    capped = builder.build()
    kept = [lm for lm in landmarks if lm.seq < 30]
    assert builder.over_cap["o0"] == sum(lm.origin == "o0" for lm in landmarks) - 30
    assert capped.canonical == build_global_map(kept, params).canonical


def test_a_landmark_that_changes_no_candidates_reruns_no_ransac() -> None:
    """Pairs touching the changed origin are re-matched, but RANSAC reruns only where candidates moved."""
    _, _, landmarks = strip_scene(18, [(0, 300), (200, 500), (400, 700)])
    stranger = MapLandmark("o1", 999, np.array([250.0, 100.0, 0.0]), np.full(512, 7, dtype=np.uint8))
    builder = GlobalMapBuilder()
    builder.add(landmarks)
    builder.build()
    assert builder.pairs_realigned == 3
    builder.add([stranger])
    after = builder.build()
    assert builder.pairs_recomputed == 2 and builder.pairs_realigned == 0
    assert after.canonical == build_global_map(landmarks + [stranger]).canonical
    echo = MapLandmark("o1", 1000, np.array([260.0, 90.0, 0.0]), landmarks[0].histogram)
    builder.add([echo])
    builder.build()
    assert builder.pairs_realigned >= 1


def with_exact_ties(landmarks: list[MapLandmark], seed: int) -> list[MapLandmark]:
    """A third of the landmarks take one of four others' histograms, bit for bit: scores tie exactly."""
    rng = np.random.default_rng(seed)
    sources = [landmarks[i].histogram for i in rng.choice(len(landmarks), 4, replace=False)]
    copied = set(rng.choice(len(landmarks), len(landmarks) // 3, replace=False).tolist())
    return [MapLandmark(lm.origin, lm.seq, lm.position, sources[k % 4]) if k in copied else lm
            for k, lm in enumerate(landmarks)]


@pytest.mark.parametrize("mutual", [False, True])
def test_the_candidate_cache_builds_the_whole_blocks_map_in_any_order(mutual: bool) -> None:
    """Incremental builds through the candidate cache against a one-shot build correlating whole blocks."""
    _, _, landmarks = strip_scene(19, [(0, 300), (200, 500), (400, 700), (100, 400)], noise_m=0.5, wrong=0.4)
    landmarks = with_exact_ties(landmarks, 20)
    params = MappingParams(mutual=mutual)
    reference = GlobalMapBuilder(params, whole_blocks=True)
    reference.add(landmarks)
    expected = reference.build()
    assert sum(s.accepted for s in expected.pairs.values()) >= 3
    rng = np.random.default_rng(21)
    for _ in range(6):
        builder = GlobalMapBuilder(params)
        for chunk in random_chunks(rng, landmarks):  # seqs arrive out of order, later ones in the middle
            builder.add(chunk)
            builder.build()
        assert builder.build().canonical == expected.canonical


def test_an_origin_over_the_cap_gets_its_lowest_seqs_late_and_builds_the_whole_blocks_map() -> None:
    _, _, landmarks = strip_scene(22, [(0, 400), (300, 700)])
    params = MappingParams(max_landmarks_per_origin=30, mutual=False)
    reference = GlobalMapBuilder(params, whole_blocks=True)
    reference.add(landmarks)
    expected = reference.build()
    builder = GlobalMapBuilder(params)
    by_seq = sorted(landmarks, key=lambda lm: -lm.seq)  # highest first: every low seq evicts a kept one
    for start in range(0, len(by_seq), 25):
        builder.add(by_seq[start:start + 25])
        builder.build()
    assert builder.over_cap["o0"] > 0
    assert builder.build().canonical == expected.canonical


def test_a_conflicting_record_that_wins_after_a_build_rebuilds_the_one_shot_map() -> None:
    """The kept record of a seq changes after its pairs were cached: positions moved, histogram the same."""
    _, _, landmarks = strip_scene(23, [(0, 400), (300, 700)])
    params = MappingParams(mutual=False)
    fused = next(lm for lm in build_global_map(landmarks, params).landmarks if len(lm.sources) == 2)
    original = next(lm for lm in landmarks if lm.key == fused.sources[0])  # an inlier of the accepted pair
    forged = MapLandmark(original.origin, original.seq, original.position + 30.0, original.histogram)
    winner, loser = sorted((original, forged), key=lambda lm: lm.position.tobytes() + lm.histogram.tobytes())
    builder = GlobalMapBuilder(params)
    builder.add([loser if lm is original else lm for lm in landmarks])
    before = builder.build()
    builder.add([winner])  # the smaller encoding replaces the held one
    assert builder.conflicts == 1
    after = builder.build()
    assert after.canonical == build_global_map([winner if lm is original else lm for lm in landmarks],
                                               params).canonical
    assert after.canonical != before.canonical
