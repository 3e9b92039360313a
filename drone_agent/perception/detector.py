"""LandmarkDetector: frames in, landmark candidates out (RDE per bin + one landmark per drop)."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import cv2
import numpy as np

from drone_agent.perception.drops import DropMinimum, DropTracker
from drone_agent.perception.frames import Grid, InvalidFrame, bin_vectors, is_finite_time, validate_frame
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


_CHANNEL_SUM = np.ones((1, 3), dtype=np.float32)  # cv2.transform's matrix: B + G + R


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
        # The tracker holds each minimum's frame: its bin's pixels place the landmark (novelty_pixel).
        return self._candidates(self._drops.update(state.density, state.mean, state.std, frame, float(t)))

    def finish(self) -> list[LandmarkCandidate]:
        """End of stream: the landmarks of drops still open."""
        return self._candidates(self._drops.finish())

    def _candidates(self, minima: list[DropMinimum]) -> list[LandmarkCandidate]:
        """Drop minima as candidates with their bin's (row, col) and pixel rectangle."""
        found = []
        for m in minima:
            frame = m.frame
            row, col = divmod(m.bin_index, self.grid.cols)
            height, width = frame.shape[:2]
            rect = self.grid.bin_rect(row, col, height, width)
            x, y, w, h = rect
            u, v = novelty_pixel(frame[y:y + h, x:x + w], self._density.mu[m.bin_index], self.grid)
            pixel = (x + u, y + v)
            found.append(LandmarkCandidate(frame, m.t, m.frame_index, (row, col), rect, m.density, pixel))
        return found


def novelty_pixel(pixels: np.ndarray, mean: np.ndarray, grid: Grid) -> tuple[float, float]:
    """Where in a bin the novelty lies, in the bin's own pixel coordinates (u, v): the centroid of its
    `pixels` (BGR) weighted by the squared distance of each one's colour from its sub-bin's running mean
    (RDE's mu, `mean`) to the fourth power, so that the weight sits on what made the drop (a roof, a
    pond), not on the ground around it; the bin's centre if no pixel strays. About 0.2 ms for a bin of
    a 640x480 frame, for each landmark (not each frame).

    The paper keeps the whole frame; DESIGN.md places a landmark under its bin's centre. But what made
    the drop may sit anywhere in a bin, and two drones' bins frame it differently: the same thing must be
    found where it is, whatever the bin around it. The matched landmarks' true ground points were a
    median 4.1-4.2 m apart at the bin centre in six 50-drone swarm-sim runs, 3.5-3.6 m at the sub-bins'
    centres weighted by their colour's distance (squared). Pixel by pixel, offline (tools/eval_sim_merge.py,
    every frame of 120 s flights at 3 fps, every pair searched; 10 drones seeds 1 and 2, 25 and 50 drones):
    3.16/3.47/3.44/3.23 -> 2.48/2.85/2.89/2.66 m apart (median), the worst frame 0.56/0.55/0.60/0.97 ->
    0.54/0.42/0.26/0.52 deg and 1.37/1.79/2.41/4.66 -> 0.91/2.15/1.83/3.69 m, the fused RMS 0.77/0.90/0.79/
    1.07 -> 0.56/0.86/0.71/0.99 m. The squared distance alone moved the gap the other way (3.30 m for the
    first), squared once more half as far (2.87/3.15/3.09 m); to the eighth power, the most stray 2-10 %
    of the pixels alone, or a 7-pixel blur of the distances first, about as far as here, no better over all.
    On the real survey (tests/test_real_merge.py, the agent's 7x7 bins) the shared places rose from 298 to
    322, the true candidates from 62 to 70, and the merge came out 0.66 deg and 5.95 m off against 1.20 and
    8.48.
    """
    height, width = pixels.shape[:2]
    # the sub-bins cut evenly, within a pixel of bin_vectors' cut
    bands = (np.arange(grid.sub_rows + 1) * height) // grid.sub_rows
    spans = np.diff((np.arange(grid.sub_cols + 1) * width) // grid.sub_cols)
    means = (mean.reshape(grid.sub_rows, grid.sub_cols, 3) * 255.0).astype(np.float32)  # the pixels' scale
    expected = np.repeat(means, spans, axis=1)  # per band of sub-bins, one row of the bin's width
    strays = pixels.astype(np.float32)
    for band in range(grid.sub_rows):  # a row broadcast down a band: numpy's slow path is a 3-vector per block
        strays[bands[band]:bands[band + 1]] -= expected[band]
    strays *= strays
    weights = cv2.transform(strays, _CHANNEL_SUM)  # per pixel: the squared distance, one channel
    weights *= weights
    weights *= weights  # to the fourth power: two squarings take a third of cv2.pow's time
    moments = cv2.moments(weights)
    if not moments["m00"] > 0:
        return width / 2.0, height / 2.0
    return moments["m10"] / moments["m00"] + 0.5, moments["m01"] / moments["m00"] + 0.5
