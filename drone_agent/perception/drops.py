"""Density drops (paper III.B): one landmark per drop, the frame at the drop's minimum density.

A bin is in a drop while D < mean(D) - k*std(D); when D comes back the drop ends and yields the
frame that had the lowest D inside it. All bins are tracked together with array operations; the
tracker keeps a reference to each bin's running-minimum frame, never a copy.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class DropMinimum:
    """The lowest point of one finished drop: which bin, which frame (k, t, payload), how low."""

    bin_index: int
    frame_index: int
    t: float
    density: float
    frame: Any


class _Capture:
    """One frame as seen by the tracker, shared by every bin whose minimum it holds."""

    __slots__ = ("frame", "t", "index")

    def __init__(self, frame: Any, t: float, index: int) -> None:
        self.frame, self.t, self.index = frame, t, index


class DropTracker:
    """Finds density drops per bin; frames 1..warmup only prime it and start no drop.

    A dip must clear the threshold by `tolerance`: on a still scene D and its statistics differ only
    by float rounding (~1e-15), and that must not read as drops. One grey level moves D by ~1e-5.
    """

    def __init__(self, n_bins: int, k: float = 1.0, warmup: int = 10, tolerance: float = 1e-9) -> None:
        if n_bins < 1:
            raise ValueError(f"n_bins must be positive, got {n_bins}")
        if not np.isfinite(k) or k < 0:
            raise ValueError(f"k must be a finite number >= 0, got {k}")
        if warmup < 1:
            raise ValueError(f"warmup must be at least 1 frame (std is 0 at the first), got {warmup}")
        if not np.isfinite(tolerance) or tolerance < 0:
            raise ValueError(f"tolerance must be a finite number >= 0, got {tolerance}")
        self.n_bins, self.k, self.warmup, self.tolerance = n_bins, float(k), int(warmup), float(tolerance)
        self.frames_seen = 0
        self._in_drop = np.zeros(n_bins, dtype=bool)
        self._from_warmup = np.zeros(n_bins, dtype=bool)
        self._minimum = np.full(n_bins, np.inf)
        self._captures = np.empty(n_bins, dtype=object)

    def update(self, density: np.ndarray, mean: np.ndarray, std: np.ndarray, frame: Any, t: float) -> list[DropMinimum]:
        """Take one frame's per-bin density statistics; return the minima of drops that just ended."""
        for name, values in (("density", density), ("mean", mean), ("std", std)):
            if values.shape != (self.n_bins,) or not np.all(np.isfinite(values)):
                raise ValueError(f"{name} must be {self.n_bins} finite values, got shape {values.shape}")
        self.frames_seen += 1
        below = density < mean - self.k * std - self.tolerance
        if self.frames_seen <= self.warmup:
            self._from_warmup = below
            return []
        # A drop already under way when the warm-up ends is ignored until it is over.
        self._from_warmup &= below
        active = below & ~self._from_warmup
        ended = self._in_drop & ~active
        finished = self._collect(np.flatnonzero(ended))
        improved = active & (~self._in_drop | (density < self._minimum))
        if improved.any():
            self._minimum = np.where(improved, density, self._minimum)
            self._captures[improved] = _Capture(frame, t, self.frames_seen)
        self._in_drop = active
        return finished

    def finish(self) -> list[DropMinimum]:
        """End of stream: close every open drop and return its minimum."""
        finished = self._collect(np.flatnonzero(self._in_drop))
        self._in_drop[:] = False
        return finished

    def _collect(self, bins: np.ndarray) -> list[DropMinimum]:
        """Minima of the given bins' drops, releasing the frames they held."""
        found = []
        for i in bins:
            capture = self._captures[i]
            found.append(DropMinimum(int(i), capture.index, capture.t, float(self._minimum[i]), capture.frame))
            self._captures[i] = None
        self._minimum[bins] = np.inf
        return found
