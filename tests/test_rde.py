"""RDE: the recursive updates equal a direct batch computation over the same frames."""
from __future__ import annotations

import numpy as np
import pytest

from drone_agent.perception.frames import Grid, bin_vectors
from drone_agent.perception.rde import RecursiveDensity

GRIDS = [Grid(), Grid(1, 1, 1, 1), Grid(2, 4, 3, 2), Grid(4, 3, 2, 5)]


def _direct_bin_vectors(frame: np.ndarray, grid: Grid) -> np.ndarray:
    """Sub-bin means by plain slicing, BGR per sub-bin, sub-bins row-major inside each bin."""
    height, width = frame.shape[:2]
    n_rows, n_cols = grid.rows * grid.sub_rows, grid.cols * grid.sub_cols
    ys = [(i * height) // n_rows for i in range(n_rows + 1)]
    xs = [(j * width) // n_cols for j in range(n_cols + 1)]
    vectors = []
    for r in range(grid.rows):
        for c in range(grid.cols):
            parts = []
            for sr in range(grid.sub_rows):
                for sc in range(grid.sub_cols):
                    i, j = r * grid.sub_rows + sr, c * grid.sub_cols + sc
                    block = frame[ys[i] : ys[i + 1], xs[j] : xs[j + 1]].astype(np.float64)
                    parts.extend(block.mean(axis=(0, 1)) / 255.0)
            vectors.append(parts)
    return np.array(vectors)


def _random_frames(rng: np.random.Generator, count: int, height: int, width: int) -> list[np.ndarray]:
    """Noise on a per-frame colour cast, so bins differ from frame to frame and density varies."""
    frames = []
    for _ in range(count):
        cast = rng.integers(0, 200, size=3)
        noise = rng.integers(0, 56, size=(height, width, 3))
        frames.append((cast + noise).astype(np.uint8))
    return frames


@pytest.mark.parametrize("grid", GRIDS, ids=lambda g: f"{g.rows}x{g.cols}/{g.sub_rows}x{g.sub_cols}")
@pytest.mark.parametrize("shape", [(48, 64), (37, 53)])
def test_bin_vectors_are_exact_sub_bin_means(grid: Grid, shape: tuple[int, int]) -> None:
    frame = np.random.default_rng(3).integers(0, 256, size=(*shape, 3), dtype=np.uint8)
    assert np.allclose(bin_vectors(frame, grid), _direct_bin_vectors(frame, grid), atol=1e-12, rtol=0)


def test_bin_vector_channels_are_bgr() -> None:
    frame = np.zeros((9, 9, 3), dtype=np.uint8)
    frame[..., 2] = 255  # red in OpenCV's BGR order
    vector = bin_vectors(frame, Grid())[0]
    assert list(vector[:3]) == [0.0, 0.0, 1.0]


@pytest.mark.parametrize("grid", GRIDS, ids=lambda g: f"{g.rows}x{g.cols}/{g.sub_rows}x{g.sub_cols}")
@pytest.mark.parametrize("seed", [0, 1])
def test_recursive_updates_equal_batch_computation(grid: Grid, seed: int) -> None:
    rng = np.random.default_rng(seed)
    frames = _random_frames(rng, 40, 45, 61)
    vectors = np.stack([_direct_bin_vectors(f, grid) for f in frames])  # (k, bins, dim)
    rde = RecursiveDensity(grid.n_bins, grid.vector_length)
    densities = []
    for k in range(1, len(frames) + 1):
        state = rde.update(bin_vectors(frames[k - 1], grid))
        seen = vectors[:k]
        mu = seen.mean(axis=0)
        scalar = (seen**2).sum(axis=2).mean(axis=0)
        s_k = seen[-1]
        density = 1.0 / (1.0 + ((s_k - mu) ** 2).sum(axis=1) + scalar - (mu**2).sum(axis=1))
        densities.append(density)
        history = np.stack(densities)
        running_means = np.cumsum(history, axis=0) / np.arange(1, k + 1)[:, None]
        paper_var = ((history - running_means) ** 2).mean(axis=0)
        assert state.k == k
        np.testing.assert_allclose(rde.mu, mu, atol=1e-9, rtol=0)
        np.testing.assert_allclose(rde.scalar, scalar, atol=1e-9, rtol=0)
        np.testing.assert_allclose(state.density, density, atol=1e-9, rtol=0)
        np.testing.assert_allclose(state.mean, history.mean(axis=0), atol=1e-9, rtol=0)
        np.testing.assert_allclose(state.std, np.sqrt(paper_var), atol=1e-9, rtol=0)
    assert np.ptp(np.stack(densities)) > 0.01, "the frames should make the density move"


def test_paper_variance_sits_below_the_population_variance() -> None:
    """The paper's (D_k - Dbar_k)^2 term uses the running mean: its variance never exceeds np.var."""
    rng = np.random.default_rng(5)
    grid = Grid()
    rde = RecursiveDensity(grid.n_bins, grid.vector_length)
    densities, gaps = [], []
    for frame in _random_frames(rng, 30, 27, 27):
        state = rde.update(bin_vectors(frame, grid))
        densities.append(state.density)
        gaps.append(np.var(np.stack(densities), axis=0) - state.std**2)
    gaps_array = np.stack(gaps)
    assert np.all(gaps_array >= -1e-15)
    assert gaps_array[-1].max() > 0


def test_first_frame_has_density_one_and_no_spread() -> None:
    rde = RecursiveDensity(2, 3)
    state = rde.update(np.array([[0.1, 0.2, 0.3], [0.9, 0.0, 0.5]]))
    assert np.allclose(state.density, 1.0) and np.all(state.std == 0.0)


def test_memory_is_constant_over_the_stream() -> None:
    """No frame history: the same four arrays are updated in place whatever the stream length."""
    rde = RecursiveDensity(9, 27)
    arrays = (rde.mu, rde.scalar, rde.mean_density, rde.var_density)
    for vectors in np.random.default_rng(2).random((50, 9, 27)):
        rde.update(vectors)
    after = (rde.mu, rde.scalar, rde.mean_density, rde.var_density)
    assert all(before is now for before, now in zip(arrays, after)), "state is updated in place"


def test_wrong_vector_shape_is_refused() -> None:
    with pytest.raises(ValueError, match="shape"):
        RecursiveDensity(9, 27).update(np.zeros((9, 26)))
