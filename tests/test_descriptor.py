"""Descriptors: quantised colour histograms, and similarity that agrees with HISTCMP_CORREL (Eq. 1)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from drone_agent.perception.descriptor import colour_histogram, landmark_histogram
from drone_agent.perception.similarity import correlation_matrix, normalised


def test_correlation_matches_opencv_histcmp_correl() -> None:
    rng = np.random.default_rng(7)
    a = rng.integers(0, 256, size=(5, 512)).astype(np.uint8)
    b = rng.integers(0, 256, size=(4, 512)).astype(np.uint8)
    ours = correlation_matrix(a, b)
    for i in range(5):
        for j in range(4):
            expected = cv2.compareHist(a[i].astype(np.float32), b[j].astype(np.float32), cv2.HISTCMP_CORREL)
            assert abs(ours[i, j] - expected) < 1e-5


def test_constant_histogram_correlates_with_nothing() -> None:
    flat = np.full((1, 512), 9, dtype=np.uint8)
    other = np.arange(512, dtype=np.float32)[None, :] % 255
    assert correlation_matrix(flat, other)[0, 0] == 0.0
    assert not np.any(np.isnan(normalised(flat)))


def _reference_hsv888(image: np.ndarray) -> np.ndarray:
    """Raw 8x8x8 counts of OpenCV HSV by integer arithmetic (hue 0-179 in 8 bins, S and V by 32)."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(np.int64)
    index = (hsv[:, 0] * 8 // 180) * 64 + (hsv[:, 1] >> 5) * 8 + (hsv[:, 2] >> 5)
    return np.bincount(index, minlength=512)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hsv_histogram_is_the_quantised_colour_count(seed: int) -> None:
    image = np.random.default_rng(seed).integers(0, 256, size=(60, 70, 3), dtype=np.uint8)
    hist = colour_histogram(image, "hsv888")
    counts = _reference_hsv888(image)
    assert hist.dtype == np.uint8 and hist.shape == (512,) and hist.max() == 255
    np.testing.assert_array_equal(hist, np.rint(counts * 255.0 / counts.max()).astype(np.uint8))
    assert correlation_matrix(hist, counts)[0, 0] > 0.999


def test_bgr_histogram_counts_raw_channels() -> None:
    image = np.zeros((4, 4, 3), dtype=np.uint8)
    image[:2] = (255, 0, 0)  # blue in BGR
    image[2:] = (0, 0, 40)  # dark red
    hist = colour_histogram(image, "bgr888")
    assert hist[7 * 64] == 255 and hist[1] == 255 and hist.sum() == 510


def test_histogram_ignores_image_size() -> None:
    image = np.random.default_rng(4).integers(0, 256, size=(30, 40, 3), dtype=np.uint8)
    np.testing.assert_array_equal(colour_histogram(image), colour_histogram(np.tile(image, (2, 3, 1))))


def test_different_colours_do_not_match_and_equal_ones_do() -> None:
    rng = np.random.default_rng(8)
    green = np.clip(rng.normal((40, 160, 60), 15, size=(50, 50, 3)), 0, 255).astype(np.uint8)
    roof = np.clip(rng.normal((50, 60, 180), 15, size=(50, 50, 3)), 0, 255).astype(np.uint8)
    green_again = np.clip(rng.normal((40, 160, 60), 15, size=(50, 50, 3)), 0, 255).astype(np.uint8)
    hists = np.stack([colour_histogram(i) for i in (green, roof, green_again)])
    corr = correlation_matrix(hists, hists)
    assert corr[0, 2] > 0.7 and corr[0, 1] < 0.2


def test_landmark_histogram_describes_the_bin_only() -> None:
    frame = np.zeros((90, 90, 3), dtype=np.uint8)
    frame[30:60, 60:90] = (0, 200, 0)
    np.testing.assert_array_equal(landmark_histogram(frame, (60, 30, 30, 30)), colour_histogram(frame[30:60, 60:90]))
    assert correlation_matrix(landmark_histogram(frame, (60, 30, 30, 30)), colour_histogram(frame))[0, 0] < 0.9


@pytest.mark.parametrize(
    "image",
    [np.zeros((0, 5, 3), np.uint8), np.zeros((5, 5), np.uint8), np.zeros((5, 5, 3), np.uint16), np.zeros((5, 5, 4), np.uint8), "x"],
    ids=["empty", "grey", "16-bit", "4-channel", "not-an-array"],
)
def test_bad_images_are_refused(image: object) -> None:
    with pytest.raises(ValueError):
        colour_histogram(image)  # type: ignore[arg-type]


def test_unknown_scheme_is_refused() -> None:
    with pytest.raises(ValueError, match="hsv888"):
        colour_histogram(np.zeros((2, 2, 3), np.uint8), "rgb444")
