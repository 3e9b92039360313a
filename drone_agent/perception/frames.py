"""Frame validation and bin vectors: a frame cut into a grid of bins, each bin into sub-bins.

A bin's vector holds the mean B, G, R (OpenCV's channel order; RDE is blind to the order) of its
sub-bins scaled to [0, 1], sub-bin by sub-bin in row-major order: 3x3 sub-bins give 27 numbers.
"""
from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass

import cv2
import numpy as np


class InvalidFrame(ValueError):
    """A frame the detector refuses; `reason` is a short code suitable for counting."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Grid:
    """Bins per frame (rows x cols) and sub-bins per bin (rows x cols)."""

    rows: int = 3
    cols: int = 3
    sub_rows: int = 3
    sub_cols: int = 3

    def __post_init__(self) -> None:
        for name in ("rows", "cols", "sub_rows", "sub_cols"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"Grid.{name} must be a positive int, got {value!r}")

    @property
    def n_bins(self) -> int:
        """Bins per frame."""
        return self.rows * self.cols

    @property
    def vector_length(self) -> int:
        """Length of one bin's vector: three colours per sub-bin."""
        return 3 * self.sub_rows * self.sub_cols

    def bin_rect(self, row: int, col: int, height: int, width: int) -> tuple[int, int, int, int]:
        """Pixel rectangle (x, y, w, h) of bin (row, col) in a frame of the given size."""
        y0, y1 = (row * height) // self.rows, ((row + 1) * height) // self.rows
        x0, x1 = (col * width) // self.cols, ((col + 1) * width) // self.cols
        return x0, y0, x1 - x0, y1 - y0


def validate_frame(frame: object, grid: Grid, expected_shape: tuple[int, ...] | None) -> np.ndarray:
    """Return `frame` as a BGR uint8 array or raise InvalidFrame saying why it cannot be used."""
    if not isinstance(frame, np.ndarray):
        raise InvalidFrame("not_array", f"expected a numpy array, got {type(frame).__name__}")
    if frame.size == 0:
        raise InvalidFrame("empty", f"frame has no pixels (shape {frame.shape})")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise InvalidFrame("not_bgr", f"expected shape (H, W, 3) BGR, got {frame.shape}")
    if frame.dtype != np.uint8:
        raise InvalidFrame("not_uint8", f"expected uint8 pixels, got {frame.dtype}")
    height, width = frame.shape[:2]
    if height < grid.rows * grid.sub_rows or width < grid.cols * grid.sub_cols:
        raise InvalidFrame(
            "too_small",
            f"{width}x{height} is smaller than the {grid.cols * grid.sub_cols}x{grid.rows * grid.sub_rows} sub-bin grid",
        )
    if expected_shape is not None and frame.shape != expected_shape:
        raise InvalidFrame("size_changed", f"frame shape {frame.shape} differs from the stream's {expected_shape}")
    return frame


@dataclass(frozen=True)
class _Layout:
    """Where the sub-bins of one frame size lie: row bands, column starts, 1 / (255 * area)."""

    bands: tuple[tuple[int, int], ...]
    column_starts: np.ndarray
    inverse_areas: np.ndarray


def _edges(height: int, width: int, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Sub-bin boundaries (rows, columns): each side cut into near-equal integer spans, bins on whole sub-bins."""
    n_rows, n_cols = grid.rows * grid.sub_rows, grid.cols * grid.sub_cols
    return (np.arange(n_rows + 1) * height) // n_rows, (np.arange(n_cols + 1) * width) // n_cols


@functools.lru_cache(maxsize=16)
def _layout(height: int, width: int, grid: Grid) -> _Layout:
    """Where the sub-bins lie, computed once per frame size."""
    ys, xs = _edges(height, width, grid)
    areas = np.diff(ys)[:, None, None] * np.diff(xs)[None, :, None] * 255.0
    return _Layout(tuple((int(a), int(b)) for a, b in zip(ys[:-1], ys[1:])), xs[:-1], 1.0 / areas)


def bin_vectors(frame: np.ndarray, grid: Grid) -> np.ndarray:
    """Vectors of all bins, shape (n_bins, vector_length) float64 in [0, 1], bins in row-major order.

    Exact sub-bin means: one SIMD row-sum (cv2.reduce) per band of sub-bin rows, then a column
    reduceat; about 3x cheaper here than an area resize to the sub-bin grid (which also rounds).
    """
    height, width = frame.shape[:2]
    layout = _layout(height, width, grid)
    band_sums = np.empty((len(layout.bands), width, 3), dtype=np.int32)
    for i, (top, bottom) in enumerate(layout.bands):
        cv2.reduce(frame[top:bottom], 0, cv2.REDUCE_SUM, dst=band_sums[i : i + 1], dtype=cv2.CV_32S)
    # int64 for the column sums: int32 could overflow on huge frames.
    means = np.add.reduceat(band_sums, layout.column_starts, axis=1, dtype=np.int64) * layout.inverse_areas
    blocks = means.reshape(grid.rows, grid.sub_rows, grid.cols, grid.sub_cols, 3).transpose(0, 2, 1, 3, 4)
    vectors: np.ndarray = blocks.reshape(grid.n_bins, grid.vector_length)
    return vectors


def is_finite_time(t: object) -> bool:
    """True for a usable timestamp (a real, finite number)."""
    return isinstance(t, numbers.Real) and not isinstance(t, bool) and math.isfinite(t)
