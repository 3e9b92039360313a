"""A PNG of the global map over the world, like the paper's Fig. 9/11, drawn with cv2 only.

Background: the world, downscaled and faded; per drone in its own colour the true track (thin) and the
estimated one (thick), fused landmarks as dots, each origin's frame as an arrow (estimated: filled tip,
true: thin), and a scale bar. Every input is in WORLD metres (north, east); map estimates there first
with the consensus-to-world fit from truth.landmark_rms.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from tools.swarm_sim.frames import StartFrame
from tools.swarm_sim.world import WorldInfo

ARROW_M = 40.0


@dataclass(frozen=True)
class MapLayers:
    """What to draw, all in world north/east metres; origins as (north, east, yaw_rad)."""

    true_tracks: Mapping[str, np.ndarray] = field(default_factory=dict)
    estimated_tracks: Mapping[str, np.ndarray] = field(default_factory=dict)
    landmarks: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    true_origins: Mapping[str, StartFrame] = field(default_factory=dict)
    estimated_origins: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)


def drone_colours(names: list[str]) -> dict[str, tuple[int, int, int]]:
    """A distinct saturated BGR colour per drone, evenly spaced in hue over the sorted names."""
    ordered = sorted(names)
    if not ordered:
        return {}
    hues = np.array([[[int(180 * i / max(1, len(ordered))), 230, 235]] for i in range(len(ordered))], np.uint8)
    bgr = cv2.cvtColor(hues.reshape(-1, 1, 3), cv2.COLOR_HSV2BGR).reshape(-1, 3)
    return {name: tuple(int(v) for v in bgr[i]) for i, name in enumerate(ordered)}


def _nice_length(target_m: float) -> float:
    """1, 2 or 5 times a power of ten, not above target_m."""
    power = 10 ** math.floor(math.log10(target_m))
    return max(m * power for m in (1, 2, 5) if m * power <= target_m)


def draw_map(world: np.ndarray, info: WorldInfo, layers: MapLayers, max_side_px: int = 1600) -> np.ndarray:
    """The map picture as a BGR array whose longer side is at most max_side_px."""
    if max_side_px < 64:
        raise ValueError(f"max_side_px must be >= 64, got {max_side_px}")
    scale = min(1.0, max_side_px / max(info.width_px, info.height_px))
    size = (max(1, round(info.width_px * scale)), max(1, round(info.height_px * scale)))
    canvas = cv2.resize(np.asarray(world), size, interpolation=cv2.INTER_AREA)
    canvas = cv2.addWeighted(canvas, 0.55, np.full_like(canvas, 255), 0.45, 0.0)
    px_per_m = scale / info.metres_per_pixel

    def to_px(points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        return np.round((info.world_to_pixel(pts) + 0.5) * scale - 0.5).astype(np.int32)

    colours = drone_colours(sorted(set(layers.true_tracks) | set(layers.estimated_tracks)
                                   | set(layers.true_origins) | set(layers.estimated_origins)))
    for name, track in sorted(layers.true_tracks.items()):
        cv2.polylines(canvas, [to_px(track).reshape(-1, 1, 2)], False, colours[name], 1, cv2.LINE_AA)
    for name, track in sorted(layers.estimated_tracks.items()):
        cv2.polylines(canvas, [to_px(track).reshape(-1, 1, 2)], False, colours[name], 3, cv2.LINE_AA)
    for col, row in to_px(layers.landmarks):
        cv2.circle(canvas, (int(col), int(row)), 4, (255, 255, 255), -1, cv2.LINE_AA)
        cv2.circle(canvas, (int(col), int(row)), 2, (0, 0, 0), -1, cv2.LINE_AA)
    for name, start in sorted(layers.true_origins.items()):
        _arrow(canvas, to_px, (start.north_m, start.east_m, start.yaw_rad), colours[name], 1)
    for name, pose in sorted(layers.estimated_origins.items()):
        _arrow(canvas, to_px, pose, colours[name], 3)
    _scale_bar(canvas, px_per_m)
    return canvas


def _arrow(canvas: np.ndarray, to_px: Callable[[np.ndarray], np.ndarray], pose: tuple[float, float, float],
           colour: tuple[int, int, int], thickness: int) -> None:
    """A frame's origin and its x axis, ARROW_M long."""
    north, east, yaw = pose
    ends = to_px(np.array([[north, east], [north + ARROW_M * math.cos(yaw), east + ARROW_M * math.sin(yaw)]]))
    if len(ends) == 2:
        cv2.arrowedLine(canvas, tuple(int(v) for v in ends[0]), tuple(int(v) for v in ends[1]), colour,
                        thickness, cv2.LINE_AA, tipLength=0.3)
        cv2.circle(canvas, tuple(int(v) for v in ends[0]), thickness + 2, colour, -1, cv2.LINE_AA)


def _scale_bar(canvas: np.ndarray, px_per_m: float) -> None:
    """A black-and-white bar of a round length in the lower-left corner, labelled in metres."""
    h, w = canvas.shape[:2]
    length_m = _nice_length(0.2 * w / px_per_m)
    length_px = int(round(length_m * px_per_m))
    x0, y0 = 20, h - 25
    cv2.rectangle(canvas, (x0 - 6, y0 - 28), (x0 + length_px + 6, y0 + 12), (255, 255, 255), -1)
    cv2.rectangle(canvas, (x0, y0), (x0 + length_px, y0 + 6), (0, 0, 0), -1)
    cv2.putText(canvas, f"{length_m:g} m", (x0, y0 - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                cv2.LINE_AA)


def write_map_png(path: Path, world: np.ndarray, info: WorldInfo, layers: MapLayers,
                  max_side_px: int = 1600) -> Path:
    """Draw the map and write it as PNG; a failed write raises OSError."""
    image = draw_map(world, info, layers, max_side_px)
    path = Path(path)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")
    return path
