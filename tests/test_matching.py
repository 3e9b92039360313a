"""Candidate matching: Eq. 1 threshold, mutual-best and top-k, same correlations as OpenCV."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from drone_agent.mapping.matching import (
    HeldDescriptors,
    candidates_from_scores,
    match_candidates,
)
from drone_agent.mapping.synthetic import random_histograms
from drone_agent.perception.similarity import normalised


def noisy_copies(rng: np.random.Generator, hists: np.ndarray, sigma: float) -> np.ndarray:
    return np.clip(hists + rng.normal(0, sigma, hists.shape), 0, 255).astype(np.uint8)


def test_mutual_best_pairs_each_copy_with_its_original() -> None:
    rng = np.random.default_rng(1)
    a = random_histograms(rng, 40)
    order = rng.permutation(40)
    b = noisy_copies(rng, a[order], 6.0)
    found = match_candidates(normalised(a), normalised(b))
    assert len(found) == 40
    assert np.array_equal(order[found.index_b], found.index_a)
    for i, j, value in zip(found.index_a, found.index_b, found.correlation):
        expected = cv2.compareHist(a[i].astype(np.float32), b[j].astype(np.float32), cv2.HISTCMP_CORREL)
        assert abs(value - expected) < 1e-5


def test_threshold_drops_unrelated_histograms() -> None:
    rng = np.random.default_rng(2)
    a, b = random_histograms(rng, 30), random_histograms(rng, 30)
    assert len(match_candidates(normalised(a), normalised(b), min_correlation=0.6)) == 0
    loose = match_candidates(normalised(a), normalised(b), min_correlation=-1.0)
    assert len(loose) > 0 and np.all(loose.correlation < 0.6)


def test_mutual_keeps_one_of_two_lookalikes_and_top_k_keeps_both() -> None:
    rng = np.random.default_rng(3)
    base = random_histograms(rng, 5)
    twin = noisy_copies(rng, base[:1], 4.0)
    a = base
    b = np.vstack([noisy_copies(rng, base[:1], 4.0), twin, base[1:]])
    mutual = match_candidates(normalised(a), normalised(b))
    row_zero = mutual.index_b[mutual.index_a == 0]
    assert row_zero.size == 1
    wide = match_candidates(normalised(a), normalised(b), top_k=2, mutual=False)
    assert set(wide.index_b[wide.index_a == 0].tolist()) == {0, 1}


def test_empty_sides_and_bad_parameters() -> None:
    some = normalised(random_histograms(np.random.default_rng(4), 3))
    assert len(match_candidates(some, np.zeros((0, 512), dtype=np.float32))) == 0
    with pytest.raises(ValueError):
        match_candidates(some, some, top_k=0)
    with pytest.raises(ValueError):
        match_candidates(some, some, min_correlation=1.5)


def test_held_descriptors_equal_an_opencv_loop_and_grow() -> None:
    rng = np.random.default_rng(5)
    held = random_histograms(rng, 300)
    bank = HeldDescriptors(capacity=16)
    for chunk in np.array_split(held, 7):
        bank.add(chunk)
    assert bank.count == 300
    query = random_histograms(rng, 1)[0]
    expected = np.array([cv2.compareHist(query.astype(np.float32), row.astype(np.float32), cv2.HISTCMP_CORREL)
                         for row in held])
    assert np.allclose(bank.correlate(query), expected, atol=1e-5)
    near = noisy_copies(rng, held[[17, 230]], 3.0)
    assert set(bank.matches(near[0]).tolist()) == {17}
    assert 230 in bank.matches(near[1]).tolist()


def test_held_descriptors_refuse_bad_histograms_and_flat_queries_match_nothing() -> None:
    bank = HeldDescriptors()
    bank.add(random_histograms(np.random.default_rng(6), 4))
    assert not np.any(bank.correlate(np.full(512, 7, dtype=np.uint8)))
    for bad in (np.zeros(511), np.full(512, np.nan), -np.ones(512)):
        with pytest.raises(ValueError):
            bank.correlate(bad)
        with pytest.raises(ValueError):
            bank.add(bad)


def test_either_way_candidates_are_symmetric_in_the_two_sides() -> None:
    rng = np.random.default_rng(5)
    a, b = random_histograms(rng, 25), random_histograms(rng, 18)
    b[:6] = noisy_copies(rng, a[:6], 8.0)
    scores = normalised(a) @ normalised(b).T
    for k, mutual in ((1, False), (2, False), (2, True)):
        forward = candidates_from_scores(scores, 0.1, k, mutual)
        backward = candidates_from_scores(scores.T, 0.1, k, mutual)
        assert (sorted(zip(forward.index_a.tolist(), forward.index_b.tolist()))
                == sorted(zip(backward.index_b.tolist(), backward.index_a.tolist())))
    union = candidates_from_scores(scores, 0.1, 1, mutual=False)
    best = candidates_from_scores(scores, 0.1, 1, mutual=True)
    assert len(best) < len(union) and set(zip(best.index_a, best.index_b)) <= set(zip(union.index_a, union.index_b))
