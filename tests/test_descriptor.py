"""Descriptor similarity agrees with OpenCV's HISTCMP_CORREL, the paper's Eq. 1."""
from __future__ import annotations

import cv2
import numpy as np

from drone_agent.perception.descriptor import correlation_matrix, normalised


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
