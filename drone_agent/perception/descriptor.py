"""Colour-histogram descriptors and their similarity (the paper's Eq. 1, Pearson correlation).

Correlation is invariant to the histogram's scale, so descriptors are stored quantised to uint8 and
compared as zero-mean, unit-norm float32 rows (perception/similarity.py).
"""
from __future__ import annotations

import cv2
import numpy as np


HISTOGRAM_BINS = 8
SCHEMES = ("hsv888", "bgr888")
DEFAULT_SCHEME = "hsv888"
_RANGES = {"hsv888": [0, 180, 0, 256, 0, 256], "bgr888": [0, 256, 0, 256, 0, 256]}


def colour_histogram(image: np.ndarray, scheme: str = DEFAULT_SCHEME) -> np.ndarray:
    """8x8x8 colour histogram of a BGR uint8 image, flattened (512,) and quantised to uint8 (max 255).

    "hsv888" bins OpenCV's HSV (hue 0-179), "bgr888" the raw channels; quantising keeps Eq. 1 intact
    up to rounding because correlation ignores scale.
    """
    if scheme not in _RANGES:
        raise ValueError(f"unknown histogram scheme {scheme!r}; known: {', '.join(SCHEMES)}")
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
        raise ValueError(f"expected a non-empty (H, W, 3) image, got {getattr(image, 'shape', type(image))}")
    if image.dtype != np.uint8:
        raise ValueError(f"expected uint8 pixels, got {image.dtype}")
    pixels = cv2.cvtColor(image, cv2.COLOR_BGR2HSV) if scheme == "hsv888" else image
    counts = np.asarray(cv2.calcHist([pixels], [0, 1, 2], None, [HISTOGRAM_BINS] * 3, _RANGES[scheme])).ravel()
    quantised: np.ndarray = np.rint(counts * (255.0 / counts.max())).astype(np.uint8)
    return quantised


def landmark_histogram(frame: np.ndarray, rect: tuple[int, int, int, int], scheme: str = DEFAULT_SCHEME) -> np.ndarray:
    """The landmark's descriptor: the histogram of its bin (x, y, w, h), not of the whole frame.

    On the real survey the bin's histogram matched cross-strip pairs about twice as precisely at the
    0.6 threshold as the whole frame's, and HSV beat BGR there (tools/eval_descriptor.py).
    """
    x, y, w, h = rect
    return colour_histogram(frame[y : y + h, x : x + w], scheme)
