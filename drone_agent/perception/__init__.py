"""Landmark detection from a nadir camera (paper III.A/B): pure code, no threads or I/O."""
