"""Pairwise map alignment and the deterministic global map: pure code, no I/O."""
