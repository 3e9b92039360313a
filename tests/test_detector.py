"""LandmarkDetector: candidates from real and synthetic frames; bad frames refused, counted, harmless."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drone_agent.perception.descriptor import landmark_histogram
from drone_agent.perception.detector import LandmarkCandidate, LandmarkDetector
from drone_agent.perception.duplicates import DuplicateFilter
from drone_agent.perception.frames import Grid, InvalidFrame


def _field(rng: np.random.Generator, height: int = 90, width: int = 120) -> np.ndarray:
    """A grey-green field with a little sensor noise."""
    base = np.array([70, 120, 90], dtype=np.int16)
    return np.clip(base + rng.integers(-2, 3, size=(height, width, 3)), 0, 255).astype(np.uint8)


def _stream(seed: int, count: int = 30) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [_field(rng) for _ in range(count)]


def test_a_red_roof_in_one_bin_is_the_landmark() -> None:
    frames = [np.full((90, 120, 3), (70, 120, 90), dtype=np.uint8) for _ in range(30)]
    roof = frames[20].copy()
    roof[35:55, 85:115] = (40, 40, 200)
    frames[20] = roof
    detector = LandmarkDetector(warmup=5)
    found: list[LandmarkCandidate] = []
    for index, frame in enumerate(frames):
        found += detector.update(frame, 100.0 + index)
    found += detector.finish()
    assert len(found) == 1
    (landmark,) = found
    assert landmark.frame is roof and landmark.t == 120.0 and landmark.frame_index == 21
    assert landmark.bin == (1, 2) and landmark.rect == (80, 30, 40, 30)
    assert landmark.pixel == pytest.approx((100.0, 45.0), abs=0.5)  # the roof fills the bin's middle
    assert 0.0 < landmark.density < 1.0
    np.testing.assert_array_equal(landmark.bin_pixels(), roof[30:60, 80:120])


def _landmark_of(frames: list[np.ndarray]) -> LandmarkCandidate:
    detector = LandmarkDetector(warmup=5)
    found = [c for index, frame in enumerate(frames) for c in detector.update(frame, float(index))]
    (landmark,) = found + detector.finish()
    return landmark


def test_the_landmark_lies_where_the_novelty_is_in_its_bin() -> None:
    field = np.full((90, 120, 3), (70, 120, 90), dtype=np.uint8)
    frames = [field.copy() for _ in range(30)]
    frames[20][31:39, 108:119] = (40, 40, 200)  # a small roof in the bin's top right sub-bin (106..120, 30..40)
    landmark = _landmark_of(frames)
    assert landmark.bin == (1, 2)
    assert landmark.pixel == pytest.approx((113.5, 35.0), abs=0.5)  # the roof's own centre, pixel by pixel


def test_a_roof_across_sub_bins_is_found_at_its_centre_on_textured_ground() -> None:
    rng = np.random.default_rng(7)
    frames = [_field(rng) for _ in range(30)]
    frames[20][41:53, 88:110] = (40, 40, 200)  # across four sub-bins of bin (1, 2), none filled
    detector = LandmarkDetector(warmup=5)
    found = [c for index, frame in enumerate(frames) for c in detector.update(frame, float(index))]
    landmark = min(found + detector.finish(), key=lambda c: c.density)  # the roof's drop, not the noise's
    assert landmark.bin == (1, 2) and landmark.frame is frames[20]
    assert landmark.pixel == pytest.approx((99.0, 47.0), abs=0.5)  # a sub-bin weighting would pull it to one


def test_a_bin_that_changes_evenly_keeps_its_centre() -> None:
    frames = [np.full((90, 120, 3), (70, 120, 90), dtype=np.uint8) for _ in range(30)]
    frames[20][30:60, 80:120] = (40, 40, 200)  # the whole bin turns red: no sub-bin stands out
    landmark = _landmark_of(frames)
    assert landmark.pixel == pytest.approx((100.0, 45.0), abs=0.5)


@pytest.mark.parametrize("shape", [(479, 641), (361, 643), (37, 29)])
def test_odd_sized_frames_are_accepted_and_bins_tile_them(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(1)
    detector = LandmarkDetector()
    for index in range(5):
        detector.update(rng.integers(0, 256, size=(*shape, 3), dtype=np.uint8), float(index))
    assert detector.frames_accepted == 5 and not detector.rejected
    covered = np.zeros(shape, dtype=int)
    for row in range(3):
        for col in range(3):
            x, y, w, h = detector.grid.bin_rect(row, col, *shape)
            covered[y : y + h, x : x + w] += 1
    assert np.all(covered == 1)


BAD_FRAMES = {
    "empty": (np.zeros((0, 0, 3), np.uint8), "empty"),
    "grey": (np.zeros((90, 120), np.uint8), "not_bgr"),
    "bgra": (np.zeros((90, 120, 4), np.uint8), "not_bgr"),
    "1x1": (np.zeros((1, 1, 3), np.uint8), "too_small"),
    "smaller-than-grid": (np.zeros((8, 120, 3), np.uint8), "too_small"),
    "16-bit": (np.zeros((90, 120, 3), np.uint16), "not_uint8"),
    "float": (np.full((90, 120, 3), np.nan, np.float32), "not_uint8"),
    "resized": (np.zeros((91, 120, 3), np.uint8), "size_changed"),
    "not-an-array": ([[1, 2, 3]], "not_array"),
    "none": (None, "not_array"),
}


@pytest.mark.parametrize("name", sorted(BAD_FRAMES))
def test_bad_frame_is_refused_counted_and_leaves_state_intact(name: str) -> None:
    bad, reason = BAD_FRAMES[name]
    frames = _stream(4)
    clean, probed = LandmarkDetector(warmup=3), LandmarkDetector(warmup=3)
    clean_out, probed_out = [], []
    for index, frame in enumerate(frames):
        clean_out += clean.update(frame, float(index))
        if index in (1, 12):
            with pytest.raises(InvalidFrame) as error:
                probed.update(bad, float(index))  # type: ignore[arg-type]
            assert error.value.reason == reason and reason in str(error.value)
        probed_out += probed.update(frame, float(index))
    assert probed.rejected == {reason: 2}
    assert probed.frames_accepted == clean.frames_accepted == len(frames)
    key = [(c.frame_index, c.bin, c.density) for c in clean_out]
    assert key and key == [(c.frame_index, c.bin, c.density) for c in probed_out]


@pytest.mark.parametrize(("t", "reason"), [(float("nan"), "bad_time"), (float("inf"), "bad_time"), ("5", "bad_time"), (1.0, "time_went_back")])
def test_bad_timestamps_are_refused(t: object, reason: str) -> None:
    detector = LandmarkDetector()
    frame = _field(np.random.default_rng(0))
    detector.update(frame, 2.0)
    with pytest.raises(InvalidFrame, match=reason):
        detector.update(frame, t)  # type: ignore[arg-type]
    assert detector.rejected[reason] == 1 and detector.frames_accepted == 1
    detector.update(frame, 2.0)
    assert detector.frames_accepted == 2


def test_invalid_frame_is_a_value_error() -> None:
    assert issubclass(InvalidFrame, ValueError)


@pytest.mark.parametrize("bad", [{"rows": 0}, {"sub_cols": -1}, {"cols": 2.5}, {"rows": True}])
def test_bad_grid_is_refused(bad: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        Grid(**bad)  # type: ignore[arg-type]


def _frame_time(path: Path) -> float:
    return float(path.stem)


def test_real_survey_landmarks_spread_over_the_flight(village_dir: Path) -> None:
    paths = sorted((village_dir / "frames").glob("*.jpg"), key=_frame_time)
    assert len(paths) > 100
    detector, duplicates = LandmarkDetector(), DuplicateFilter()
    candidates: list[LandmarkCandidate] = []
    for path in paths:
        frame = cv2.imread(str(path))
        assert frame is not None, path
        candidates += detector.update(frame, _frame_time(path))
    candidates += detector.finish()
    kept = [c for c in candidates if duplicates.admit(landmark_histogram(c.frame, c.rect)).kept]
    start, end = _frame_time(paths[0]), _frame_time(paths[-1])
    tenths = np.histogram([c.t for c in kept], bins=10, range=(start, end))[0]
    print(f"\nreal survey: {len(paths)} frames, {len(candidates)} candidates, {len(kept)} landmarks kept "
          f"after the duplicate filter; per tenth of the flight: {tenths.tolist()}")
    assert np.count_nonzero(tenths) >= 8
    assert duplicates.dropped == len(candidates) - len(kept) > 0
    assert len({(c.frame_index, c.bin) for c in kept}) == len(kept)


def test_numpy_timestamps_and_strided_frames_are_accepted() -> None:
    detector = LandmarkDetector()
    wide = _field(np.random.default_rng(2), 90, 240)
    detector.update(wide[:, ::2], np.float32(1.5))  # type: ignore[arg-type]
    detector.update(np.ascontiguousarray(wide[:, 1::2]), np.int64(2))  # type: ignore[arg-type]
    assert detector.frames_accepted == 2 and not detector.rejected
