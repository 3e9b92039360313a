"""Which ground each drone covers: a grid of square areas, one per drone, inside a margin of spare ground."""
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


def area_layout(n_drones: int, cell_m: float = 220.0, margin_m: float = 120.0) -> AreaLayout:
    """Lay N drones on a near-square grid of cell_m squares; neighbours share edges, so footprints overlap."""
    if n_drones < 1:
        raise ValueError(f"n_drones must be >= 1, got {n_drones}")
    if not (cell_m > 0 and margin_m >= 0 and math.isfinite(cell_m) and math.isfinite(margin_m)):
        raise ValueError(f"cell_m must be > 0 and margin_m >= 0, got {cell_m}, {margin_m}")
    cols = math.ceil(math.sqrt(n_drones))
    rows = math.ceil(n_drones / cols)
    areas = []
    for index in range(n_drones):
        row, col = divmod(index, cols)
        north_max = margin_m + (rows - row) * cell_m
        east_min = margin_m + col * cell_m
        areas.append(DroneArea(index, north_max - cell_m, north_max, east_min, east_min + cell_m))
    return AreaLayout(tuple(areas), rows * cell_m + 2 * margin_m, cols * cell_m + 2 * margin_m,
                      cell_m, margin_m)
