"""Exact batched correlation: OpenCV's HISTCMP_CORREL, and the same bits however rows are stacked."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from drone_agent.mapping.correlation import FLOAT32_EXACT, HistogramRows, correlations
from drone_agent.mapping.synthetic import random_histograms


def test_equals_opencv_histcmp_correl() -> None:
    rng = np.random.default_rng(1)
    a, b = random_histograms(rng, 12), random_histograms(rng, 9)
    b[:3] = np.clip(a[:3].astype(int) + rng.integers(-5, 6, (3, 512)), 0, 255).astype(np.uint8)
    found = correlations(HistogramRows.of(a), HistogramRows.of(b))
    expected = np.array([[cv2.compareHist(x.astype(np.float32), y.astype(np.float32), cv2.HISTCMP_CORREL)
                          for y in b] for x in a])
    assert np.allclose(found, expected, atol=1e-9)
    assert np.all(np.diag(found[:3, :3]) > 0.9)


@pytest.mark.parametrize("dense", [False, True])
def test_a_block_of_a_stacked_product_has_the_bits_of_the_block_alone(dense: bool) -> None:
    """Dense rows (sum of squares over 2**24) take the float64 path; both must be exact."""
    rng = np.random.default_rng(2)
    parts = [random_histograms(rng, n) for n in (7, 30, 1, 12)]
    if dense:
        parts[2] = np.full((1, 512), 255, dtype=np.uint8)
        parts[2][0, :100] = rng.integers(0, 255, 100)
        assert float((parts[2].astype(np.int64) ** 2).sum()) >= FLOAT32_EXACT
    rows = [HistogramRows.of(p) for p in parts]
    stacked = correlations(rows[0], rows[1].stacked_after(rows[2:]))
    start = 0
    for part in rows[1:]:
        alone = correlations(rows[0], part)
        assert np.array_equal(stacked[:, start:start + len(part)], alone)
        assert np.array_equal(correlations(part, rows[0]), alone.T)
        start += len(part)


def test_flat_rows_correlate_with_nothing_and_bad_input_is_refused() -> None:
    flat = HistogramRows.of(np.full((2, 512), 9, dtype=np.uint8))
    some = HistogramRows.of(random_histograms(np.random.default_rng(3), 4))
    assert np.array_equal(correlations(flat, some), np.zeros((2, 4)))
    assert correlations(HistogramRows.of(np.zeros((0, 512), dtype=np.uint8)), some).shape == (0, 4)
    with pytest.raises(ValueError):
        HistogramRows.of(np.zeros((3, 512), dtype=np.float32))
    with pytest.raises(ValueError):
        correlations(some, HistogramRows.of(np.zeros((2, 256), dtype=np.uint8)))


def test_rows_taken_by_slice_or_index_correlate_to_the_same_bits_as_in_the_whole() -> None:
    """The candidate cache correlates a few new rows against slices of a stack: same bits as the whole product."""
    rng = np.random.default_rng(4)
    rows, other = HistogramRows.of(random_histograms(rng, 40)), HistogramRows.of(random_histograms(rng, 25))
    whole = correlations(rows, other)
    picked = np.array([3, 17, 18, 39])
    assert np.array_equal(correlations(rows.take(picked), other), whole[picked])
    assert np.array_equal(correlations(other, rows.take(slice(5, 30))), whole[5:30].T)
    assert np.array_equal(correlations(rows.take(picked[:1]), other.take(slice(0, 1))), whole[3:4, :1])
