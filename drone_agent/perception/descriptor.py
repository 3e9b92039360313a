"""Colour-histogram descriptors and their similarity (the paper's Eq. 1, Pearson correlation).

Correlation is invariant to the histogram's scale, so descriptors are stored quantised to uint8 and
compared as zero-mean, unit-norm float32 rows: many-vs-many is then one matrix product.
"""
from __future__ import annotations

import numpy as np


def normalised(hists: np.ndarray) -> np.ndarray:
    """Rows made zero-mean and unit-norm (float32); a constant row becomes all zeros (correlation 0)."""
    rows = np.atleast_2d(np.asarray(hists, dtype=np.float32))
    centred = rows - rows.mean(axis=1, keepdims=True)
    norms = np.linalg.norm(centred, axis=1, keepdims=True)
    return np.divide(centred, norms, out=np.zeros_like(centred), where=norms > 0)


def correlation_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Eq. 1 between every row of `a` and every row of `b`: shape (len(a), len(b)), values in [-1, 1]."""
    return normalised(a) @ normalised(b).T
