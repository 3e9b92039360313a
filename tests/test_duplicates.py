"""DuplicateFilter: a landmark too similar to a kept one (Eq. 1 > threshold) is dropped."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from drone_agent.perception.similarity import normalised
from drone_agent.perception.duplicates import DuplicateFilter


def _variants(rng: np.random.Generator, bases: int, per_base: int, noise: float) -> list[np.ndarray]:
    """Histograms in families: a random base plus noise, shuffled."""
    hists = []
    for _ in range(bases):
        base = rng.gamma(0.5, 40.0, size=512)
        for _ in range(per_base):
            hists.append(np.clip(base + rng.normal(0, noise, 512), 0, 255).astype(np.uint8))
    order = rng.permutation(len(hists))
    return [hists[i] for i in order]


@pytest.mark.parametrize(("seed", "noise"), [(0, 10.0), (1, 25.0), (2, 20.0)])
def test_decisions_match_a_loop_over_opencv_histcmp(seed: int, noise: float) -> None:
    hists = _variants(np.random.default_rng(seed), bases=6, per_base=5, noise=noise)
    duplicates = DuplicateFilter(capacity=4)
    kept_reference: list[np.ndarray] = []
    decisions, expected = [], []
    for hist in hists:
        scores = [cv2.compareHist(k.astype(np.float32), hist.astype(np.float32), cv2.HISTCMP_CORREL) for k in kept_reference]
        is_new = not scores or max(scores) <= 0.7
        if is_new:
            kept_reference.append(hist)
        expected.append(is_new)
        decision = duplicates.admit(hist)
        decisions.append(decision.kept)
        if scores:
            assert decision.best_correlation == pytest.approx(max(scores), abs=1e-5)
            assert decision.best_index == int(np.argmax(scores))
    assert decisions == expected
    assert 0 < duplicates.dropped < len(hists) and duplicates.kept == len(kept_reference)


def test_near_copy_is_dropped_and_a_different_scene_kept() -> None:
    rng = np.random.default_rng(3)
    field = rng.gamma(0.5, 40.0, size=512).clip(0, 255).astype(np.uint8)
    duplicates = DuplicateFilter()
    assert duplicates.admit(field).kept
    again = duplicates.admit(np.clip(field.astype(int) + rng.integers(-3, 4, 512), 0, 255).astype(np.uint8))
    assert not again.kept and again.best_index == 0 and again.best_correlation > 0.95
    assert duplicates.admit(rng.gamma(0.5, 40.0, size=512).clip(0, 255).astype(np.uint8)).kept
    assert (duplicates.kept, duplicates.dropped) == (2, 1)


def test_threshold_is_a_strict_bound() -> None:
    """Dropped only when the correlation exceeds the threshold; equal to it is kept."""
    rng = np.random.default_rng(9)
    first = rng.integers(0, 256, 512).astype(np.uint8)
    second = np.clip(first.astype(int) + rng.integers(-60, 61, 512), 0, 255).astype(np.uint8)
    corr = float(normalised(first)[0] @ normalised(second)[0])
    assert 0.7 < corr < 0.99
    for threshold, kept in ((corr, True), (np.nextafter(corr, 0.0), False)):
        duplicates = DuplicateFilter(threshold=threshold)
        duplicates.admit(first)
        assert duplicates.admit(second).kept is kept


def test_bank_grows_past_its_capacity_and_keeps_every_row() -> None:
    rng = np.random.default_rng(5)
    hists = [rng.integers(0, 256, 512).astype(np.uint8) for _ in range(20)]
    duplicates = DuplicateFilter(capacity=2)
    assert all(duplicates.admit(h).kept for h in hists)
    np.testing.assert_allclose(duplicates.bank, normalised(np.stack(hists)), atol=1e-6)
    assert duplicates.bank.dtype == np.float32 and not duplicates.bank.flags.writeable


@pytest.mark.parametrize(
    "bad", [np.zeros(511, np.uint8), np.zeros((2, 512), np.uint8), np.full(512, np.nan)], ids=["short", "2-D", "nan"]
)
def test_bad_histogram_is_refused_and_changes_nothing(bad: np.ndarray) -> None:
    duplicates = DuplicateFilter()
    duplicates.admit(np.arange(512) % 256)
    with pytest.raises(ValueError):
        duplicates.admit(bad)
    assert (duplicates.kept, duplicates.dropped) == (1, 0)


@pytest.mark.parametrize("kwargs", [{"threshold": 1.5}, {"length": 1}, {"capacity": 0}])
def test_bad_parameters_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        DuplicateFilter(**kwargs)  # type: ignore[arg-type]


def test_with_a_radius_only_the_same_look_at_the_same_place_is_a_duplicate() -> None:
    rng = np.random.default_rng(3)
    look = rng.integers(0, 256, 512).astype(np.uint8)
    other_look = rng.integers(0, 256, 512).astype(np.uint8)
    places = DuplicateFilter(threshold=0.7, radius_m=15.0, capacity=1)
    assert places.admit(look, np.array([0.0, 0.0, 0.0])).kept
    assert not places.admit(look, np.array([10.0, 5.0, 0.0])).kept  # same look, 11 m away
    assert places.admit(look, np.array([40.0, 0.0, 0.0])).kept  # same look elsewhere: a repeat worth matching
    assert places.admit(other_look, np.array([1.0, 1.0, 0.0])).kept  # another look at the same place
    assert not places.admit(look, np.array([38.0, 3.0, 0.0])).kept  # near the kept repeat, after the bank grew
    assert (places.kept, places.dropped) == (3, 2)
    with pytest.raises(ValueError, match="position"):
        places.admit(look)
    with pytest.raises(ValueError, match="finite"):
        places.admit(look, np.array([np.nan, 0.0]))
    assert (places.kept, places.dropped) == (3, 2)


def test_without_a_radius_the_place_is_ignored_as_in_the_paper() -> None:
    look = np.arange(512) % 251
    looks_only = DuplicateFilter(threshold=0.7)
    assert looks_only.admit(look, np.array([0.0, 0.0])).kept
    assert not looks_only.admit(look, np.array([500.0, 0.0])).kept
