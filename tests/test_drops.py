"""Drop tracking: exactly one landmark per drop, at its minimum, nothing from the warm-up."""
from __future__ import annotations

import numpy as np
import pytest

from drone_agent.perception.drops import DropMinimum, DropTracker

MEAN, STD = 0.5, 0.1  # threshold at k=1: 0.4


def _run(tracker: DropTracker, series: np.ndarray, k_mean: float = MEAN, k_std: float = STD) -> list[DropMinimum]:
    """Feed a (frames, bins) density series with a fixed mean/std; frame payload is its index."""
    found: list[DropMinimum] = []
    n_bins = series.shape[1]
    for index, density in enumerate(series):
        found += tracker.update(density, np.full(n_bins, k_mean), np.full(n_bins, k_std), ("frame", index), float(index) / 10)
    return found


def test_one_landmark_per_drop_at_its_minimum() -> None:
    quiet = [0.5] * 3
    one_bin = quiet + [0.35, 0.30, 0.32, 0.45] + quiet + [0.20] + quiet + [0.39, 0.38, 0.10, 0.38, 0.5]
    found = _run(DropTracker(1, warmup=3), np.array(one_bin)[:, None])
    assert [(m.frame_index, m.density, m.frame) for m in found] == [
        (5, 0.30, ("frame", 4)),
        (11, 0.20, ("frame", 10)),
        (17, 0.10, ("frame", 16)),
    ]
    assert [m.t for m in found] == [0.4, 1.0, 1.6]


def test_bins_drop_independently_and_together() -> None:
    series = np.full((12, 3), 0.5)
    series[4:7, 0] = [0.3, 0.2, 0.25]   # bin 0: one drop, minimum at frame 5
    series[5:9, 2] = [0.1, 0.3, 0.05, 0.3]  # bin 2: one drop, minimum at frame 7
    series[9, 1] = 0.39                 # bin 1: a one-frame drop
    found = _run(DropTracker(3, warmup=2), series)
    assert sorted((m.bin_index, m.frame) for m in found) == [(0, ("frame", 5)), (1, ("frame", 9)), (2, ("frame", 7))]


def test_warm_up_emits_nothing_even_for_deep_drops() -> None:
    series = np.array([0.1, 0.1, 0.5, 0.5, 0.5, 0.5])[:, None]
    assert _run(DropTracker(1, warmup=3), series) == []


def test_a_drop_under_way_when_warm_up_ends_is_ignored_until_over() -> None:
    series = np.array([0.5, 0.2, 0.1, 0.05, 0.3, 0.5, 0.3, 0.5])[:, None]
    found = _run(DropTracker(1, warmup=2), series)
    assert [m.frame for m in found] == [("frame", 6)]


def test_k_sets_the_depth_a_drop_needs() -> None:
    series = np.array([0.5, 0.5, 0.35, 0.5, 0.25, 0.5])[:, None]
    assert [m.frame for m in _run(DropTracker(1, k=1.0, warmup=2), series)] == [("frame", 2), ("frame", 4)]
    assert [m.frame for m in _run(DropTracker(1, k=2.0, warmup=2), series)] == [("frame", 4)]


def test_finish_closes_open_drops_and_releases_frames() -> None:
    tracker = DropTracker(2, warmup=1)
    assert _run(tracker, np.array([[0.5, 0.5], [0.3, 0.5], [0.2, 0.3], [0.25, 0.5]])) == [
        DropMinimum(1, 3, 0.2, 0.3, ("frame", 2))
    ]
    assert [(m.bin_index, m.frame) for m in tracker.finish()] == [(0, ("frame", 2))]
    assert tracker.finish() == []
    assert all(c is None for c in tracker._captures)


def test_minimum_frame_is_the_object_passed_not_a_copy() -> None:
    tracker = DropTracker(1, warmup=1)
    frames = [np.zeros((2, 2, 3), np.uint8) for _ in range(4)]
    found = []
    for frame, d in zip(frames, [0.5, 0.3, 0.2, 0.5]):
        found += tracker.update(np.array([d]), np.array([MEAN]), np.array([STD]), frame, 0.0)
    assert len(found) == 1 and found[0].frame is frames[2]


def _reference_drops(series: np.ndarray, k: float, warmup: int) -> list[tuple[int, int]]:
    """(bin, frame) of each drop's minimum with running mean/std, by a plain loop per bin."""
    found = []
    for b in range(series.shape[1]):
        d = series[:, b]
        means = np.cumsum(d) / np.arange(1, len(d) + 1)
        below = [d[i] < means[i] - k * np.std(d[: i + 1]) for i in range(len(d))]
        i = 0
        while i < len(d):
            if below[i]:
                j = i
                while j < len(d) and below[j]:
                    j += 1
                if i >= warmup:
                    found.append((b, i + int(np.argmin(d[i:j]))))
                i = j
            else:
                i += 1
    return sorted(found)


@pytest.mark.parametrize("seed", range(5))
def test_matches_a_plain_loop_on_random_series(seed: int) -> None:
    rng = np.random.default_rng(seed)
    series = rng.random((120, 6))
    tracker, found = DropTracker(6, k=0.8, warmup=7), []
    for index, d in enumerate(series):
        k = index + 1
        mean = series[:k].mean(axis=0)
        std = series[:k].std(axis=0)
        found += tracker.update(d, mean, std, index, float(index))
    found += tracker.finish()
    expected = _reference_drops(series, 0.8, 7)
    assert len(expected) > 10
    assert sorted((m.bin_index, m.frame) for m in found) == expected


@pytest.mark.parametrize("bad", [np.zeros(2), np.array([np.nan, 0.5, 0.5])])
def test_bad_statistics_are_refused(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        DropTracker(3).update(bad, np.zeros(3), np.zeros(3), None, 0.0)


@pytest.mark.parametrize(
    "kwargs", [{"n_bins": 0}, {"n_bins": 3, "k": -1.0}, {"n_bins": 3, "warmup": 0}, {"n_bins": 3, "tolerance": float("nan")}]
)
def test_bad_parameters_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        DropTracker(**kwargs)  # type: ignore[arg-type]


def test_rounding_noise_on_a_still_scene_is_not_a_drop() -> None:
    """D = 1 - 1e-15 against a mean of 1 and std 0 is float noise, not a landmark."""
    noisy = 1.0 - np.array([0, 1e-15, 0, 2e-15, 0, 0, 1e-15, 0])[:, None]
    assert _run(DropTracker(1, warmup=2), noisy, k_mean=1.0, k_std=0.0) == []
    assert len(_run(DropTracker(1, warmup=2, tolerance=0.0), noisy, k_mean=1.0, k_std=0.0)) == 2  # frame 1 is warm-up
