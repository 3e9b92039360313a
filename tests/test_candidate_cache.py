"""The candidate cache gives exactly candidates_from_scores on each pair's whole block, however rows arrive."""
from __future__ import annotations

import numpy as np
import pytest

from drone_agent.mapping.candidate_cache import CandidateCache
from drone_agent.mapping.correlation import correlations
from drone_agent.mapping.global_map import OriginSet
from drone_agent.mapping.landmark import MapLandmark
from drone_agent.mapping.matching import candidates_from_scores
from drone_agent.mapping.synthetic import random_histograms

THRESHOLDS = (-1.0, 0.0, 0.3, 0.6)


def tied_landmarks(seed: int, origins: int = 4, per_origin: int = 14) -> list[MapLandmark]:
    """Landmarks whose histograms come from a pool of 6 (exact ties within and across origins), some flat
    (correlation 0 with everything, ties again), with seqs scattered so late ones land in the middle."""
    rng = np.random.default_rng(seed)
    pool = np.concatenate([random_histograms(rng, 6), np.full((1, 512), 3, dtype=np.uint8)])
    landmarks = []
    for k in range(origins):
        for seq in rng.choice(200, size=per_origin, replace=False).tolist():
            position = rng.uniform(-50.0, 50.0, 3)
            landmarks.append(MapLandmark(f"o{k}", seq, position, pool[int(rng.integers(len(pool)))]))
    return landmarks


def held_sets(landmarks: list[MapLandmark], limit: int | None = None) -> dict[str, OriginSet]:
    names = sorted({lm.origin for lm in landmarks})
    return {name: OriginSet.of(name, [lm for lm in landmarks if lm.origin == name], limit) for name in names}


def assert_exact(cache: CandidateCache, sets: dict[str, OriginSet], askers: list[str] | None = None) -> None:
    """Every pair, asked from either side (or from `askers`' sides), equals candidates_from_scores on its
    whole block (index order too)."""
    names = sorted(sets)
    for mutual in (False, True):
        for threshold in THRESHOLDS:
            for origin in askers or names:
                others = [name for name in names if name != origin]
                for first, second, found, _ in cache.pairs_of(origin, others, threshold, mutual):
                    block = correlations(sets[first].rows, sets[second].rows)
                    expected = candidates_from_scores(block, threshold, 1, mutual)
                    assert np.array_equal(found.index_a, expected.index_a), (first, second, threshold, mutual)
                    assert np.array_equal(found.index_b, expected.index_b), (first, second, threshold, mutual)
                    assert np.array_equal(found.correlation, expected.correlation)


@pytest.mark.parametrize("seed", range(6))
def test_batches_in_any_order_with_ties_and_seqs_in_the_middle_match_the_whole_blocks(seed: int) -> None:
    """Odd seeds correlate a few rows at a time (chunks that split an origin's new rows)."""
    landmarks = tied_landmarks(seed)
    rng = np.random.default_rng(100 + seed)
    order = rng.permutation(len(landmarks))
    cache, held = CandidateCache(block_entries=150 if seed % 2 else 1 << 21), []
    for chunk in np.array_split(order, 7):
        held += [landmarks[i] for i in chunk]
        sets = held_sets(held)
        cache.refresh(sets)
        assert_exact(cache, sets)


@pytest.mark.parametrize("seed", range(4))
def test_a_focused_cache_keeps_its_origins_pairs_exact_in_any_order(seed: int) -> None:
    """The focus's own rows arrive late, early or between the others'; an origin relearnt over the cap too."""
    landmarks = tied_landmarks(20 + seed)
    rng = np.random.default_rng(200 + seed)
    order = rng.permutation(len(landmarks))
    cache, held = CandidateCache(block_entries=150 if seed % 2 else 1 << 21, focus="o1"), []
    for chunk in np.array_split(order, 6):
        held += [landmarks[i] for i in chunk]
        sets = held_sets(held, limit=12 if seed == 3 else None)
        cache.refresh(sets)
        if "o1" in sets:
            assert_exact(cache, sets, askers=["o1"])
    with pytest.raises(ValueError, match="o1"):
        next(cache.pairs_of("o0", ["o1"], 0.0, False))


def test_a_focused_cache_correlates_and_keeps_only_its_origins_pairs() -> None:
    """Its tables grow with the landmarks (its rows x origins, every row x 1), not landmarks x origins."""
    landmarks = tied_landmarks(30, origins=6, per_origin=20)
    sets = held_sets(landmarks)
    focused = CandidateCache(focus="o2")
    focused.refresh(sets)
    assert focused._bests.scores.shape == (20, 6) and focused._toward.scores.shape == (120, 1)
    # its rows: a best in every other origin; every other row: a best in o2
    assert np.isfinite(focused._bests.scores).sum(axis=0).tolist() == [20, 20, 0, 20, 20, 20]
    mine = focused._owner == focused._column["o2"]
    assert np.isfinite(focused._toward.scores[~mine]).all() and not np.isfinite(focused._toward.scores[mine]).any()


def test_both_sides_of_a_pair_gaining_rows_in_one_refresh_counts_each_entry_right() -> None:
    landmarks = tied_landmarks(7, origins=2, per_origin=20)
    early = [lm for lm in landmarks if lm.seq % 3]
    cache = CandidateCache()
    cache.refresh(held_sets(early))
    sets = held_sets(landmarks)  # both origins gain rows, some between their old seqs
    assert all(len(sets[name].seqs) > len(held_sets(early)[name].seqs) for name in sets)
    cache.refresh(sets)
    assert_exact(cache, sets)


def test_one_row_at_a_time_into_a_large_cache_stays_exact() -> None:
    """Rows arrive one per refresh, each a chunk of its own: the new-against-old bookkeeping alone."""
    landmarks = tied_landmarks(8, origins=3, per_origin=10)
    cache, held = CandidateCache(), landmarks[:5]
    cache.refresh(held_sets(held))
    for landmark in landmarks[5:]:
        held.append(landmark)
        cache.refresh(held_sets(held))
    assert_exact(cache, held_sets(held))


def test_an_origin_over_the_cap_whose_kept_rows_change_is_relearnt_exactly() -> None:
    landmarks = tied_landmarks(9, per_origin=12)
    o1 = sorted((lm for lm in landmarks if lm.origin == "o1"), key=lambda lm: lm.seq)
    late = o1[:3]  # the lowest seqs arrive last: each pushes a kept higher seq out of the cap
    held = [lm for lm in landmarks if lm not in late]
    cache = CandidateCache()
    cache.refresh(held_sets(held, limit=8))
    for landmark in late:
        held.append(landmark)
        sets = held_sets(held, limit=8)
        assert len(sets["o1"].seqs) == 8 and landmark.seq in sets["o1"].seqs
        cache.refresh(sets)
        assert_exact(cache, sets)


def test_a_rewritten_row_is_relearnt_and_its_pairs_get_new_versions() -> None:
    landmarks = tied_landmarks(10, origins=3)
    cache = CandidateCache()
    sets = held_sets(landmarks)
    cache.refresh(sets)
    first = {(a, b): (found, version) for a, b, found, version in cache.pairs_of("o0", ["o1", "o2"], 0.0, False)}
    again = list(cache.pairs_of("o0", ["o1", "o2"], 0.0, False))
    assert all(version == first[(a, b)][1] for a, b, _, version in again)
    assert all(np.array_equal(found.index_a, first[(a, b)][0].index_a) for a, b, found, _ in again)
    target = next(lm for lm in landmarks if lm.origin == "o0")
    moved = MapLandmark("o0", target.seq, target.position + 5.0, target.histogram)  # same histogram, moved
    sets = held_sets([moved if lm is target else lm for lm in landmarks])
    cache.refresh(sets)
    after = list(cache.pairs_of("o0", ["o1", "o2"], 0.0, False))
    assert all(version != first[(a, b)][1] for a, b, _, version in after)  # what RANSAC sees moved
    assert all(np.array_equal(found.index_b, first[(a, b)][0].index_b) for a, b, found, _ in after)
    assert_exact(cache, sets)


def test_a_version_changes_exactly_when_the_candidate_landmarks_change() -> None:
    landmarks = tied_landmarks(11, origins=2, per_origin=10)
    cache = CandidateCache()
    cache.refresh(held_sets(landmarks))
    (_, _, _, version), = cache.pairs_of("o0", ["o1"], 0.6, False)
    stranger = MapLandmark("o1", 500, np.zeros(3), np.full(512, 9, dtype=np.uint8))  # flat: correlates 0
    cache.refresh(held_sets(landmarks + [stranger]))
    (_, _, _, unchanged), = cache.pairs_of("o1", ["o0"], 0.6, False)  # asked from the other side
    assert unchanged == version
    echo = MapLandmark("o1", 201, np.ones(3), landmarks[0].histogram)  # a copy of an o0 row: correlation 1
    cache.refresh(held_sets(landmarks + [stranger, echo]))
    (_, _, found, changed), = cache.pairs_of("o0", ["o1"], 0.6, False)
    assert changed != version and len(found) >= 1
