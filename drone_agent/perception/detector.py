"""LandmarkDetector: frames in, landmark candidates out (RDE per bin + one landmark per drop)."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from drone_agent.perception.drops import DropMinimum, DropTracker
from drone_agent.perception.frames import Grid, InvalidFrame, bin_vectors, is_finite_time, validate_frame
from drone_agent.perception.rde import RecursiveDensity


@dataclass(frozen=True)
class LandmarkCandidate:
    """A landmark frame, its capture time, the bin that dropped (rect is x, y, w, h) and how low it went.

    The frame is referenced, not copied: a source must hand over a fresh array for every frame.
    """

    frame: np.ndarray
    t: float
    frame_index: int
    bin: tuple[int, int]
    rect: tuple[int, int, int, int]
    density: float

    @property
    def centre(self) -> tuple[float, float]:
        """Pixel centre (u, v) of the bin, where the landmark's ground point is."""
        x, y, w, h = self.rect
        return x + w / 2.0, y + h / 2.0

    def bin_pixels(self) -> np.ndarray:
        """A view of the bin's pixels in the frame."""
        x, y, w, h = self.rect
        return self.frame[y : y + h, x : x + w]


class LandmarkDetector:
    """Validates frames, runs RDE over all bins and emits one candidate per density drop.

    A rejected frame raises InvalidFrame, is counted in `rejected[reason]` and leaves the state as it was.
    """

    def __init__(self, grid: Grid | None = None, k: float = 1.0, warmup: int = 10) -> None:
        self.grid = grid or Grid()
        self._density = RecursiveDensity(self.grid.n_bins, self.grid.vector_length)
        self._drops = DropTracker(self.grid.n_bins, k=k, warmup=warmup)
        self._shape: tuple[int, ...] | None = None
        self._last_t = -np.inf
        self.rejected: Counter[str] = Counter()

    @property
    def frames_accepted(self) -> int:
        """Frames folded into the density so far (rejected ones excluded)."""
        return self._density.k

    def update(self, frame: np.ndarray, t: float) -> list[LandmarkCandidate]:
        """Process one BGR uint8 frame taken at time t; return the landmarks whose drops just ended."""
        try:
            frame = validate_frame(frame, self.grid, self._shape)
            if not is_finite_time(t):
                raise InvalidFrame("bad_time", f"timestamp must be a finite number, got {t!r}")
            if t < self._last_t:
                raise InvalidFrame("time_went_back", f"timestamp {t} is before the previous {self._last_t}")
        except InvalidFrame as error:
            self.rejected[error.reason] += 1
            raise
        self._shape, self._last_t = frame.shape, float(t)
        state = self._density.update(bin_vectors(frame, self.grid))
        return self._candidates(self._drops.update(state.density, state.mean, state.std, frame, float(t)))

    def finish(self) -> list[LandmarkCandidate]:
        """End of stream: the landmarks of drops still open."""
        return self._candidates(self._drops.finish())

    def _candidates(self, minima: list[DropMinimum]) -> list[LandmarkCandidate]:
        """Drop minima as candidates with their bin's (row, col) and pixel rectangle."""
        found = []
        for m in minima:
            row, col = divmod(m.bin_index, self.grid.cols)
            height, width = m.frame.shape[:2]
            rect = self.grid.bin_rect(row, col, height, width)
            found.append(LandmarkCandidate(m.frame, m.t, m.frame_index, (row, col), rect, m.density))
        return found
