"""LandmarkDetector: frames in, landmark candidates out (RDE per bin + one landmark per drop)."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from drone_agent.perception.drops import DropMinimum, DropTracker
from drone_agent.perception.frames import (Grid, InvalidFrame, bin_vectors, is_finite_time, sub_bin_centres,
                                           validate_frame)
from drone_agent.perception.rde import RecursiveDensity


@dataclass(frozen=True)
class LandmarkCandidate:
    """A landmark frame, its capture time, the bin that dropped (rect is x, y, w, h), how low it went,
    and the pixel (u, v) whose ground point is the landmark's position (see novelty_pixel).

    The frame is referenced, not copied: a source must hand over a fresh array for every frame.
    """

    frame: np.ndarray
    t: float
    frame_index: int
    bin: tuple[int, int]
    rect: tuple[int, int, int, int]
    density: float
    pixel: tuple[float, float]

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
        vectors = bin_vectors(frame, self.grid)
        state = self._density.update(vectors)
        # The tracker holds each minimum's frame with its bin vectors, which place the landmark in its bin.
        return self._candidates(self._drops.update(state.density, state.mean, state.std, (frame, vectors), float(t)))

    def finish(self) -> list[LandmarkCandidate]:
        """End of stream: the landmarks of drops still open."""
        return self._candidates(self._drops.finish())

    def _candidates(self, minima: list[DropMinimum]) -> list[LandmarkCandidate]:
        """Drop minima as candidates with their bin's (row, col) and pixel rectangle."""
        found = []
        for m in minima:
            frame, vectors = m.frame
            row, col = divmod(m.bin_index, self.grid.cols)
            height, width = frame.shape[:2]
            rect = self.grid.bin_rect(row, col, height, width)
            pixel = novelty_pixel(sub_bin_centres(height, width, self.grid, row, col), rect,
                                  vectors[m.bin_index], self._density.mu[m.bin_index])
            found.append(LandmarkCandidate(frame, m.t, m.frame_index, (row, col), rect, m.density, pixel))
        return found


def novelty_pixel(centres: np.ndarray, rect: tuple[int, int, int, int], vector: np.ndarray,
                  mean: np.ndarray) -> tuple[float, float]:
    """Where in a bin (rect x, y, w, h) the novelty lies: its sub-bins' `centres` weighted by the squared
    distance of each sub-bin's colour in the bin's `vector` from the bin's running mean `mean` (RDE's mu);
    the bin's centre if none strays.

    The paper keeps the whole frame; DESIGN.md places a landmark under its bin's centre. But what made
    the drop (a roof, a pond) may sit anywhere in a bin, and two drones' bins frame it differently. In
    six 50-drone swarm-sim runs each way, the matched landmarks' true ground points were a median 4.1-4.2 m
    apart at the bin centre and 3.5-3.6 m here (32% and 40% within 3 m), and the fused map 1.46-2.23 m
    RMS from the truth against 0.97-1.55 m; offline (tools/eval_sim_merge.py, every frame of 10, 25 and
    50 drones) 1.02/1.15/1.61 m against 0.79/0.89/1.11 m. In one 10-drone run each, weights squared once
    more cut the gap to 3.0 m but put the worst frame 1.3 degrees off (0.6 here), and the most changed
    sub-bin alone put one 6.2 m off (1.5 here). On the real survey (tests/test_real_merge.py, 7x7 bins)
    pairs of one place among those correlated over 0.6 rose from 281 to 354, and the merge came out
    1.2 degrees and 8.5 m off against 1.1 and 6.3 (one pair, one RANSAC).
    """
    deviation = (vector - mean).reshape(-1, 3)
    weights = np.einsum("ij,ij->i", deviation, deviation)
    total = float(weights.sum())
    if not total > 0:
        x, y, w, h = rect
        return x + w / 2.0, y + h / 2.0
    u, v = weights @ centres / total
    return float(u), float(v)
