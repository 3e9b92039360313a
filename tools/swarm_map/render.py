"""The global map as one picture, as the paper's Fig. 11 shows it, drawn with cv2 only (pure: arrays in and out).

North is up. Each fused landmark is its frame's thumbnail (outlined in its first source's colour) or a
dot when no image came; each origin's track is a line in its own colour; a scale bar, a north arrow
and a legend (naming the origins not aligned with this frame) frame the picture.
"""
from __future__ import annotations

import math
from collections.abc import Mapping

import cv2
import numpy as np

from tools.swarm_map.layers import MapLayers
from tools.swarm_sim.report_png import drone_colours

BACKGROUND = (245, 245, 245)
INK = (30, 30, 30)
MIN_SPAN_M = 20.0
MARGIN_PX = 60
FONT = cv2.FONT_HERSHEY_SIMPLEX


def nice_length(target_m: float) -> float:
    """1, 2 or 5 times a power of ten, at most `target_m` (which must be > 0)."""
    power = 10 ** math.floor(math.log10(target_m))
    return max(m * power for m in (1, 2, 5) if m * power <= target_m)


def decode_thumbnail(jpeg: bytes) -> np.ndarray | None:
    """A landmark's JPEG as a BGR frame, or None when it does not decode (a peer's bad image is skipped)."""
    frame = cv2.imdecode(np.frombuffer(jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
    return frame if frame is not None and frame.ndim == 3 and frame.size else None


class MapCanvas:
    """Metres (north, east) to pixels of a north-up picture fitting every point with a margin."""

    def __init__(self, points: np.ndarray, width: int, height: int) -> None:
        if width < 2 * MARGIN_PX + 40 or height < 2 * MARGIN_PX + 40:
            raise ValueError(f"picture of {width}x{height} is too small; at least {2 * MARGIN_PX + 40} a side")
        north_east = points[:, :2] if len(points) else np.zeros((1, 2))
        low, high = north_east.min(axis=0), north_east.max(axis=0)
        self.centre = (low + high) / 2
        span = np.maximum(high - low, MIN_SPAN_M)
        self.px_per_m = float(min((height - 2 * MARGIN_PX) / span[0], (width - 2 * MARGIN_PX) / span[1]))
        self.width, self.height = width, height

    def pixels(self, points: np.ndarray) -> np.ndarray:
        """Integer pixel (x, y) of each (north, east, ...) row."""
        north = points[:, 0] - self.centre[0]
        east = points[:, 1] - self.centre[1]
        x = self.width / 2 + east * self.px_per_m
        y = self.height / 2 - north * self.px_per_m
        return np.stack([x, y], axis=1).round().astype(np.int32)


def render_map(layers: MapLayers, thumbnails: Mapping[tuple[str, int], np.ndarray], width: int = 1200,
               height: int = 900, thumbnail_px: int = 48) -> np.ndarray:
    """The picture (height, width, 3) uint8 BGR; `thumbnails` maps a landmark source to its decoded frame."""
    tracks = [track for track in layers.tracks.values() if len(track)]
    everything = np.concatenate([layers.positions, *tracks]) if tracks else layers.positions
    canvas_map = MapCanvas(everything, width, height)
    image = np.full((height, width, 3), BACKGROUND, dtype=np.uint8)
    colours = drone_colours(sorted(set(layers.origins) | set(layers.unplaced)))
    for origin, track in sorted(layers.tracks.items()):
        _draw_track(image, canvas_map.pixels(track), colours[origin])
    for centre, refs in zip(canvas_map.pixels(layers.positions), layers.sources):
        colour = colours[refs[0][0]]
        thumbnail = next((thumbnails[ref] for ref in refs if ref in thumbnails), None)
        if thumbnail is None:
            cv2.circle(image, (int(centre[0]), int(centre[1])), 5, colour, -1, cv2.LINE_AA)
        else:
            _paste(image, thumbnail, centre, thumbnail_px, colour)
    _scale_bar(image, canvas_map.px_per_m)
    _north_arrow(image)
    _legend(image, layers, colours)
    return image


def _draw_track(image: np.ndarray, pixels: np.ndarray, colour: tuple[int, int, int]) -> None:
    if len(pixels) > 1:
        cv2.polylines(image, [pixels.reshape(-1, 1, 2)], False, colour, 3, cv2.LINE_AA)
    cv2.circle(image, (int(pixels[-1][0]), int(pixels[-1][1])), 7, colour, -1, cv2.LINE_AA)
    cv2.circle(image, (int(pixels[-1][0]), int(pixels[-1][1])), 7, INK, 1, cv2.LINE_AA)


def _paste(image: np.ndarray, frame: np.ndarray, centre: np.ndarray, side: int, colour: tuple[int, int, int]) -> None:
    """Put `frame` scaled to `side` px (longer side) centred at `centre`, clipped to the picture, outlined."""
    h, w = frame.shape[:2]
    scale = side / max(h, w)
    small = cv2.resize(frame, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    sh, sw = small.shape[:2]
    x0, y0 = int(centre[0]) - sw // 2, int(centre[1]) - sh // 2
    left, top = max(0, x0), max(0, y0)
    right, bottom = min(image.shape[1], x0 + sw), min(image.shape[0], y0 + sh)
    if right <= left or bottom <= top:
        return
    image[top:bottom, left:right] = small[top - y0:bottom - y0, left - x0:right - x0]
    cv2.rectangle(image, (x0 - 1, y0 - 1), (x0 + sw, y0 + sh), colour, 2)


def _scale_bar(image: np.ndarray, px_per_m: float) -> None:
    """A bar of a round length in the lower-left corner, labelled in metres."""
    h, w = image.shape[:2]
    length_m = nice_length(0.2 * w / px_per_m)
    length_px = int(round(length_m * px_per_m))
    x0, y0 = 20, h - 25
    cv2.rectangle(image, (x0, y0), (x0 + length_px, y0 + 6), INK, -1)
    cv2.putText(image, f"{length_m:g} m", (x0, y0 - 8), FONT, 0.5, INK, 1, cv2.LINE_AA)


def _north_arrow(image: np.ndarray) -> None:
    """An arrow pointing up (north) with an N, in the upper-right corner."""
    w = image.shape[1]
    tip, tail = (w - 35, 25), (w - 35, 75)
    cv2.arrowedLine(image, tail, tip, INK, 3, cv2.LINE_AA, tipLength=0.35)
    cv2.putText(image, "N", (w - 43, 95), FONT, 0.6, INK, 2, cv2.LINE_AA)


def _legend(image: np.ndarray, layers: MapLayers, colours: Mapping[str, tuple[int, int, int]]) -> None:
    """Title line and one colour swatch per origin, in the upper-left corner."""
    title = (f"swarm {layers.swarm}: {len(layers.positions)} landmarks, frame {layers.consensus_origin}, "
             f"map {layers.map_hash[:12] or '-'} (from {layers.agent})")
    cv2.putText(image, title, (15, 22), FONT, 0.5, INK, 1, cv2.LINE_AA)
    rows = max(1, (image.shape[0] - 120) // 20)
    origins = sorted(set(layers.origins) | set(layers.unplaced))
    if len(origins) > rows:
        cv2.putText(image, f"+{len(origins) - rows + 1} more origins", (15, 44 + 20 * (rows - 1) + 2), FONT,
                    0.45, INK, 1, cv2.LINE_AA)
        origins = origins[:rows - 1]
    for row, origin in enumerate(origins):
        y = 44 + 20 * row
        cv2.rectangle(image, (15, y - 10), (31, y + 4), colours[origin], -1)
        cv2.putText(image, f"{origin}{_legend_note(origin, layers)}", (38, y + 2), FONT, 0.45, INK, 1, cv2.LINE_AA)


def _legend_note(origin: str, layers: MapLayers) -> str:
    if origin in layers.unplaced:
        return " (not aligned: not drawn)"
    return "" if origin in layers.tracks else " (no track)"
