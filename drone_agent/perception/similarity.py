"""The paper's Eq. 1 (Pearson correlation) between histogram rows, in numpy alone.

Rows are compared as zero-mean, unit-norm float32 vectors: many-vs-many is then one matrix product.
Apart from descriptor.py (which needs OpenCV to make histograms), so that the map worker process,
which only compares them, does not load OpenCV.
"""
from __future__ import annotations

import numpy as np


def normalised(hists: np.ndarray) -> np.ndarray:
    """Rows made zero-mean and unit-norm (float32); a constant row becomes all zeros (correlation 0)."""
    rows = np.atleast_2d(np.asarray(hists, dtype=np.float32))
    centred = rows - rows.mean(axis=1, keepdims=True)
    norms = np.linalg.norm(centred, axis=1, keepdims=True)
    unit: np.ndarray = np.divide(centred, norms, out=np.zeros_like(centred), where=norms > 0)
    return unit


def correlation_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Eq. 1 between every row of `a` and every row of `b`: shape (len(a), len(b)), values in [-1, 1]."""
    product: np.ndarray = normalised(a) @ normalised(b).T
    return product
