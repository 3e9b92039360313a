"""Which ground each drone covers: square areas laid like bricks, numbered from the middle out, inside a margin.

Every other row is shifted by half a cell, so areas meet three at a corner and every two areas that touch
share a stretch of edge: there is no pair that meets only at a corner point (such a pair sees a little common
ground around one point, enough to be accepted, too little to fix a heading). Drone 0, whose frame is the
map's consensus frame (the smallest origin id), sits in the middle and the others follow by distance from it,
so the fleet is a compact, connected patch for any N and no origin is far from the reference.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class DroneArea:
    """A drone's own rectangle of ground in the world frame (metres, north/east)."""

    index: int
    north_min: float
    north_max: float
    east_min: float
    east_max: float

    @property
    def centre(self) -> tuple[float, float]:
        return (0.5 * (self.north_min + self.north_max), 0.5 * (self.east_min + self.east_max))


@dataclass(frozen=True)
class AreaLayout:
    """Areas for N drones and the size of the world that holds them (the margin keeps cameras on the map)."""

    areas: tuple[DroneArea, ...]
    extent_north_m: float
    extent_east_m: float
    cell_m: float
    margin_m: float


def area_layout(n_drones: int, cell_m: float = 150.0, margin_m: float = 120.0) -> AreaLayout:
    """Lay N drones on near-square rows of cell_m squares, odd rows shifted half a cell east, drone 0 central."""
    if n_drones < 1:
        raise ValueError(f"n_drones must be >= 1, got {n_drones}")
    if not (cell_m > 0 and margin_m >= 0 and math.isfinite(cell_m) and math.isfinite(margin_m)):
        raise ValueError(f"cell_m must be > 0 and margin_m >= 0, got {cell_m}, {margin_m}")
    cols = math.ceil(math.sqrt(n_drones))
    rows = math.ceil(n_drones / cols)
    shift = 0.5 * cell_m if rows > 1 else 0.0
    corners = [(margin_m + (rows - 1 - row) * cell_m, margin_m + col * cell_m + (row % 2) * shift)
               for row in range(rows) for col in range(cols)]
    middle_north = margin_m + 0.5 * rows * cell_m
    middle_east = margin_m + 0.5 * (cols * cell_m + shift)
    by_distance = sorted(corners, key=lambda c: (round(math.hypot(c[0] + 0.5 * cell_m - middle_north,
                                                                  c[1] + 0.5 * cell_m - middle_east), 6), c))
    areas = tuple(DroneArea(index, north, north + cell_m, east, east + cell_m)
                  for index, (north, east) in enumerate(by_distance[:n_drones]))
    return AreaLayout(areas, rows * cell_m + 2 * margin_m, cols * cell_m + shift + 2 * margin_m, cell_m, margin_m)
