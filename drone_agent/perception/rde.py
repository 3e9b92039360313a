"""Recursive Density Estimation (paper III.A), for every bin at once, in constant memory.

For frame k and bin i with vector s_k (the paper's equations, updated in this order):
    mu_k = (k-1)/k mu_{k-1} + s_k/k                  mu_1 = s_1
    S_k  = (k-1)/k S_{k-1} + ||s_k||^2/k             S_1  = ||s_1||^2
    D_k  = 1 / (1 + ||s_k - mu_k||^2 + S_k - ||mu_k||^2)
    Dbar_k = (k-1)/k Dbar_{k-1} + D_k/k              Dbar_1 = D_1
    var_k  = (k-1)/k var_{k-1} + (D_k - Dbar_k)^2/k  var_1  = 0
var_k is the paper's recursion, which is (1/k) sum_j (D_j - Dbar_j)^2: slightly below the population
variance of D_1..D_k, because each term uses the running mean of its own time.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DensityState:
    """Per-bin results of one update: density D_k, its running mean and standard deviation."""

    k: int
    density: np.ndarray
    mean: np.ndarray
    std: np.ndarray


class RecursiveDensity:
    """Per-bin RDE state: mu (n_bins, dim), S, Dbar, var (n_bins,) and the frame count k."""

    def __init__(self, n_bins: int, dim: int) -> None:
        if n_bins < 1 or dim < 1:
            raise ValueError(f"n_bins and dim must be positive, got {n_bins}, {dim}")
        self.n_bins = n_bins
        self.dim = dim
        self.k = 0
        self.mu = np.zeros((n_bins, dim))
        self.scalar = np.zeros(n_bins)
        self.mean_density = np.zeros(n_bins)
        self.var_density = np.zeros(n_bins)

    def update(self, vectors: np.ndarray) -> DensityState:
        """Fold in one frame's bin vectors, shape (n_bins, dim), and return the new densities."""
        if vectors.shape != (self.n_bins, self.dim):
            raise ValueError(f"expected bin vectors of shape {(self.n_bins, self.dim)}, got {vectors.shape}")
        self.k += 1
        old, new = (self.k - 1) / self.k, 1.0 / self.k
        self.mu *= old
        self.mu += new * vectors
        self.scalar *= old
        self.scalar += new * np.einsum("ij,ij->i", vectors, vectors)
        diff = vectors - self.mu
        spread = self.scalar - np.einsum("ij,ij->i", self.mu, self.mu)
        density = 1.0 / (1.0 + np.einsum("ij,ij->i", diff, diff) + spread)
        self.mean_density *= old
        self.mean_density += new * density
        self.var_density *= old
        self.var_density += new * (density - self.mean_density) ** 2
        return DensityState(self.k, density, self.mean_density.copy(), np.sqrt(self.var_density))
