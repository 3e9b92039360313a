"""A seeded textured ground (fields with crop rows, roads, roofs, ponds, trees, soil) in one shared .npy file.

Generated once by the simulator, vectorised (numpy gathers per band of rows, cv2 drawing per object), then
stored in vertical strips (`World`) and opened by every drone process with np.load(mmap_mode="r") so the
page cache holds one copy for all.
"""
from __future__ import annotations

import json
import math
import mmap
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from tools.swarm_sim.layout import AreaLayout

# Parcel classes and their BGR palettes: few colours, often reused, as on real farmland.
CROP, STUBBLE, SOIL, GRASS, POND, WOOD, VILLAGE = range(7)
CLASS_WEIGHTS = np.array([0.24, 0.22, 0.14, 0.09, 0.07, 0.12, 0.12])
PALETTES: dict[int, list[tuple[int, int, int]]] = {
    CROP: [(70, 140, 90), (60, 150, 120), (80, 160, 140), (50, 120, 80)],
    STUBBLE: [(110, 150, 175), (100, 140, 160), (120, 165, 190), (90, 125, 150)],
    SOIL: [(95, 115, 140), (85, 100, 125), (110, 130, 150)],
    GRASS: [(80, 135, 120), (90, 150, 135)],
    POND: [(150, 160, 110), (140, 150, 95), (120, 135, 100)],
    WOOD: [(45, 80, 55), (40, 70, 50)],
    VILLAGE: [(140, 150, 155), (125, 135, 145)],
}
ROOF_COLOURS = [(200, 90, 40), (190, 110, 60), (60, 60, 170), (150, 120, 200), (120, 120, 125),
                (225, 225, 225), (60, 85, 120), (80, 80, 85)]
ROAD_COLOUR = (175, 185, 190)
DIKE_COLOUR = (105, 130, 135)
TREE_COLOURS = [(40, 85, 50), (35, 75, 45), (50, 95, 60)]
OUTSIDE_COLOUR = (100, 120, 135)
BAND_ROWS = 1024
STRIP_PX = 128  # columns per strip of the world file
MAX_WORLD_BYTES = 4 * 2**30
HAZE_GREY = 152.0
HAZE = 0.3


@dataclass(frozen=True)
class WorldInfo:
    """The world image's geometry: pixel (col j, row i) has its centre at east=(j+0.5)*mpp, north=(H-i-0.5)*mpp."""

    metres_per_pixel: float
    width_px: int
    height_px: int
    seed: int

    @property
    def extent_north_m(self) -> float:
        return self.height_px * self.metres_per_pixel

    @property
    def extent_east_m(self) -> float:
        return self.width_px * self.metres_per_pixel

    def world_to_pixel(self, north_east: np.ndarray) -> np.ndarray:
        """World (..., 2) north/east metres to cv2 pixel coordinates (..., 2) as (col, row)."""
        pts = np.asarray(north_east, dtype=np.float64)
        col = pts[..., 1] / self.metres_per_pixel - 0.5
        row = self.height_px - 0.5 - pts[..., 0] / self.metres_per_pixel
        return np.stack([col, row], axis=-1)

    def pixel_to_world(self, col_row: np.ndarray) -> np.ndarray:
        """cv2 pixel coordinates (..., 2) as (col, row) to world north/east metres (..., 2)."""
        pix = np.asarray(col_row, dtype=np.float64)
        north = (self.height_px - 0.5 - pix[..., 1]) * self.metres_per_pixel
        east = (pix[..., 0] + 0.5) * self.metres_per_pixel
        return np.stack([north, east], axis=-1)

    def ground_to_pixel_matrix(self) -> np.ndarray:
        """3x3 affine A with [col, row, 1] = A @ [north, east, 1]."""
        inv = 1.0 / self.metres_per_pixel
        return np.array([[0.0, inv, -0.5], [-inv, 0.0, self.height_px - 0.5], [0.0, 0.0, 1.0]])


class World:
    """The ground image as the drones read it: vertical strips of STRIP_PX columns, (strips, rows, STRIP_PX, 3).

    Row-major, a frame's window (~550 rows by 440 columns at 640x480 from 90 m) made the kernel map every
    row it crossed whole, since a page fault maps the 64 KiB around it: 10-14 MB of each drone's resident
    memory for pixels it never read. A strip holds a window's rows of a few columns together.
    """

    def __init__(self, strips: np.ndarray, width_px: int) -> None:
        """`strips` of strips_shape(rows, width_px) (open_world checks a file's)."""
        self.strips = strips
        self.width_px = width_px
        self.height_px = strips.shape[1]

    @classmethod
    def from_image(cls, image: np.ndarray) -> World:
        """An in-memory world holding a copy of an (H, W, 3) image."""
        strips = np.zeros(strips_shape(image.shape[0], image.shape[1]), image.dtype)
        _put_strips(strips, 0, image)
        return cls(strips, image.shape[1])

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.height_px, self.width_px, 3

    def window(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Rows r0:r1 and columns c0:c1 of the image (inside it, not empty), one contiguous copy."""
        if not (0 <= r0 < r1 <= self.height_px and 0 <= c0 < c1 <= self.width_px):
            raise ValueError(f"window rows {r0}:{r1}, columns {c0}:{c1} is not inside a {self.shape} world")
        first, last = c0 // STRIP_PX, (c1 - 1) // STRIP_PX
        return np.concatenate([self.strips[s, r0:r1, max(0, c0 - s * STRIP_PX):min(STRIP_PX, c1 - s * STRIP_PX)]
                               for s in range(first, last + 1)], axis=1)

    def image(self) -> np.ndarray:
        """The whole (H, W, 3) image, a copy."""
        return self.window(0, self.height_px, 0, self.width_px)

    def release(self) -> None:
        """Unmap the file's pages this process touched (they stay in the shared page cache): a real drone
        has no world in memory, and every strip the camera ever saw would count in the agent's."""
        release_pages(self.strips)


def release_pages(array: np.ndarray) -> None:
    """Drop this process's pages of a memory-mapped array (np.load(mmap_mode=...)); nothing for others."""
    mapping = getattr(array, "_mmap", None)
    if isinstance(mapping, mmap.mmap):
        mapping.madvise(mmap.MADV_DONTNEED)


def strips_shape(height_px: int, width_px: int) -> tuple[int, int, int, int]:
    """The (strips, rows, STRIP_PX, 3) array that holds an image of this size (its last strip padded)."""
    return math.ceil(width_px / STRIP_PX), height_px, STRIP_PX, 3


def _put_strips(strips: np.ndarray, r0: int, rows: np.ndarray) -> None:
    """Write full-width image rows (n, W, 3) into rows r0:r0+n of every strip."""
    padded = np.zeros((rows.shape[0], strips.shape[0] * STRIP_PX, 3), rows.dtype)
    padded[:, :rows.shape[1]] = rows
    strips[:, r0:r0 + rows.shape[0]] = padded.reshape(rows.shape[0], strips.shape[0], STRIP_PX, 3).transpose(1, 0, 2, 3)


def world_info_for(layout: AreaLayout, seed: int, metres_per_pixel: float = 0.25) -> WorldInfo:
    """The world that holds a layout of drone areas at the given resolution."""
    if not (0.02 <= metres_per_pixel <= 5.0):
        raise ValueError(f"metres_per_pixel must be in [0.02, 5], got {metres_per_pixel}")
    info = WorldInfo(metres_per_pixel, math.ceil(layout.extent_east_m / metres_per_pixel),
                     math.ceil(layout.extent_north_m / metres_per_pixel), int(seed))
    size = info.width_px * info.height_px * 3
    if size > MAX_WORLD_BYTES:
        raise ValueError(f"a {info.extent_east_m:.0f} x {info.extent_north_m:.0f} m world at {metres_per_pixel} m/px "
                         f"needs {size / 2**30:.1f} GiB (cap {MAX_WORLD_BYTES / 2**30:.0f} GiB): use coarser pixels")
    return info


def _parcel_labels(rng: np.random.Generator, shape_coarse: tuple[int, int], spacing_px: float) -> np.ndarray:
    """Voronoi parcels from jittered seeds (labels 0..n-1) on a coarse grid."""
    h, w = shape_coarse
    rows = np.arange(spacing_px / 2, h, spacing_px)
    cols = np.arange(spacing_px / 2, w, spacing_px)
    grid_r, grid_c = np.meshgrid(rows, cols, indexing="ij")
    jitter = rng.uniform(-0.45, 0.45, size=(2, *grid_r.shape)) * spacing_px
    seeds_r = np.clip(grid_r + jitter[0], 0, h - 1).astype(np.int32).ravel()
    seeds_c = np.clip(grid_c + jitter[1], 0, w - 1).astype(np.int32).ravel()
    marks = np.ones((h, w), np.uint8)
    marks[seeds_r, seeds_c] = 0
    _, labels = cv2.distanceTransformWithLabels(marks, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    return (labels - 1).astype(np.int32)


def _parcel_table(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Per-parcel class, base colour, crop-row direction, period and contrast."""
    classes = rng.choice(len(CLASS_WEIGHTS), size=n, p=CLASS_WEIGHTS / CLASS_WEIGHTS.sum())
    colours = np.empty((n, 3), np.float32)
    for cls, palette in PALETTES.items():
        idx = np.flatnonzero(classes == cls)
        colours[idx] = np.asarray(palette, np.float32)[rng.integers(0, len(palette), idx.size)]
    colours += rng.normal(0.0, 5.0, size=colours.shape).astype(np.float32)
    angle = rng.uniform(0, math.pi, n)
    contrast = np.where(np.isin(classes, [CROP, STUBBLE]), rng.uniform(0.12, 0.3, n),
                        np.where(classes == SOIL, rng.uniform(0.0, 0.08, n), 0.0))
    return {
        "classes": classes,
        "colours": colours,
        "cos": np.cos(angle).astype(np.float32),
        "sin": np.sin(angle).astype(np.float32),
        "freq": (2 * math.pi / rng.uniform(1.2, 3.5, n)).astype(np.float32),
        "contrast": contrast.astype(np.float32),
    }


def _paint_parcels(out: np.ndarray, labels_coarse: np.ndarray, table: dict[str, np.ndarray],
                   scale: int, mpp: float, light_coarse: np.ndarray) -> None:
    """Fill `out` band by band: parcel colour x crop-row stripes x slow light, dikes on parcel edges.

    Everything per parcel is looked up on the coarse (about 1 m) grid and repeated up to full resolution;
    only the stripe phase and its sine are computed per pixel.
    """
    h, w = out.shape[:2]
    edges = np.zeros(labels_coarse.shape, bool)
    edges[:-1] |= labels_coarse[:-1] != labels_coarse[1:]
    edges[:, :-1] |= labels_coarse[:, :-1] != labels_coarse[:, 1:]
    colour = table["colours"][labels_coarse] * light_coarse[..., None]
    colour[edges] = DIKE_COLOUR
    coefs = np.stack([table["cos"] * table["freq"], table["sin"] * table["freq"], table["contrast"]],
                     axis=1)[labels_coarse]
    coefs[edges, 2] = 0.0
    cols_m = (np.arange(w, dtype=np.float32) + 0.5) * mpp
    band_rows = scale * max(1, BAND_ROWS // scale)
    for r0 in range(0, h, band_rows):
        r1 = min(h, r0 + band_rows)
        c0, c1 = r0 // scale, math.ceil(r1 / scale)

        def full(coarse: np.ndarray) -> np.ndarray:
            up = np.repeat(np.repeat(coarse[c0:c1], scale, axis=0), scale, axis=1)
            return up[: r1 - r0, :w]

        k = full(coefs)
        rows_m = ((np.arange(r0, r1, dtype=np.float32) + 0.5) * mpp)[:, None]
        shade = np.sin(cols_m[None, :] * k[..., 0] + rows_m * k[..., 1])
        shade *= k[..., 2]
        shade += 1.0
        band = full(colour) * shade[..., None]
        np.clip(band, 0, 255, out=band)
        out[r0:r1] = band.astype(np.uint8)


def _slow_light(rng: np.random.Generator, shape: tuple[int, int], cell_px: int) -> np.ndarray:
    """Smooth brightness variation (0.85..1.15) so equal parcels are not pixel-identical."""
    small = rng.uniform(0.85, 1.15, size=(max(2, shape[0] // cell_px), max(2, shape[1] // cell_px)))
    return cv2.resize(small.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)


def _draw_roads(img: np.ndarray, rng: np.random.Generator, mpp: float, n_roads: int) -> None:
    """Long gently winding roads across the world (a few sinusoids of 300-1200 m wavelength)."""
    h, w = img.shape[:2]
    for _ in range(n_roads):
        horizontal = rng.random() < 0.5
        length_px, span_px = (w, h) if horizontal else (h, w)
        along = np.linspace(-0.05, 1.05, 240) * length_px
        across = np.full_like(along, rng.uniform(0.05, 0.95) * span_px)
        for _wave in range(3):
            wavelength = rng.uniform(300, 1200) / mpp
            across += rng.uniform(5, 40) / mpp * np.sin(2 * math.pi * along / wavelength + rng.uniform(0, 6.3))
        pts = np.stack([along, across] if horizontal else [across, along], axis=1)
        width = max(2, int(round(rng.uniform(3.5, 7.0) / mpp)))
        cv2.polylines(img, [pts.astype(np.int32)], False, ROAD_COLOUR, width, cv2.LINE_AA)


def _draw_ponds(img: np.ndarray, rng: np.random.Generator, mpp: float, count: int) -> None:
    """Extra rounded ponds with a darker rim."""
    h, w = img.shape[:2]
    for _ in range(count):
        centre = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        axes = (int(rng.uniform(8, 30) / mpp), int(rng.uniform(6, 20) / mpp))
        angle = float(rng.uniform(0, 180))
        colour = PALETTES[POND][int(rng.integers(len(PALETTES[POND])))]
        cv2.ellipse(img, centre, axes, angle, 0, 360, (90, 110, 90), -1, cv2.LINE_AA)
        inner = (max(1, axes[0] - int(1.5 / mpp)), max(1, axes[1] - int(1.5 / mpp)))
        cv2.ellipse(img, centre, inner, angle, 0, 360, colour, -1, cv2.LINE_AA)


def _draw_trees(img: np.ndarray, rng: np.random.Generator, mpp: float, centres_px: np.ndarray) -> None:
    """Round crowns with a shadow and a lit side."""
    radii = rng.uniform(1.5, 4.5, len(centres_px)) / mpp
    colours = rng.integers(0, len(TREE_COLOURS), len(centres_px))
    for (c, r), radius, colour_index in zip(centres_px.astype(int), radii, colours):
        rad = max(1, int(radius))
        colour = TREE_COLOURS[colour_index]
        cv2.circle(img, (int(c + rad * 0.4), int(r + rad * 0.4)), rad, (30, 45, 40), -1)
        cv2.circle(img, (int(c), int(r)), rad, colour, -1, cv2.LINE_AA)
        lit = tuple(min(255, v + 25) for v in colour)
        cv2.circle(img, (int(c - rad * 0.3), int(r - rad * 0.3)), max(1, rad // 2), lit, -1)


def _draw_houses(img: np.ndarray, rng: np.random.Generator, mpp: float, centres_px: np.ndarray) -> None:
    """Rectangular houses: a shadow, then a two-shade pitched roof of one of a few colours."""
    for c, r in centres_px:
        length, width = rng.uniform(8, 16) / mpp, rng.uniform(6, 10) / mpp
        angle = rng.uniform(0, math.pi)
        along = np.array([math.cos(angle), math.sin(angle)]) * length / 2
        across = np.array([-math.sin(angle), math.cos(angle)]) * width / 2
        centre = np.array([c, r])
        quad = np.array([centre - along - across, centre + along - across,
                         centre + along + across, centre - along + across])
        shadow = quad + np.array([0.25, 0.35]) * width
        cv2.fillConvexPoly(img, shadow.astype(np.int32), (50, 55, 60), cv2.LINE_AA)
        colour = np.array(ROOF_COLOURS[int(rng.integers(len(ROOF_COLOURS)))], np.float64)
        half_a = np.array([quad[0], quad[1], centre + along, centre - along])
        half_b = np.array([centre - along, centre + along, quad[2], quad[3]])
        cv2.fillConvexPoly(img, half_a.astype(np.int32), tuple(colour.tolist()), cv2.LINE_AA)
        cv2.fillConvexPoly(img, half_b.astype(np.int32), tuple((colour * 0.8).tolist()), cv2.LINE_AA)


def _points_in_classes(rng: np.random.Generator, labels_coarse: np.ndarray, classes: np.ndarray,
                       wanted: int, scale: int, count: int) -> np.ndarray:
    """`count` random full-resolution pixel positions (col, row) lying in parcels of class `wanted`."""
    rows, cols = np.nonzero(classes[labels_coarse] == wanted)
    if rows.size == 0:
        return np.empty((0, 2))
    pick = rng.integers(0, rows.size, count)
    jitter = rng.uniform(0, scale, (count, 2))
    return np.stack([cols[pick] * scale + jitter[:, 0], rows[pick] * scale + jitter[:, 1]], axis=1)


def generate_world(info: WorldInfo) -> np.ndarray:
    """Render the whole ground for `info` (deterministic for its seed) as a BGR uint8 array."""
    out = np.empty((info.height_px, info.width_px, 3), np.uint8)
    _render_into(out, info)
    return out


def _render_into(out: np.ndarray, info: WorldInfo) -> None:
    """Fill `out` (H, W, 3) with the ground for `info`."""
    rng = np.random.default_rng(info.seed)
    mpp = info.metres_per_pixel
    scale = max(1, int(round(1.0 / mpp)))  # coarse grid: about one metre per cell
    coarse_shape = (math.ceil(info.height_px / scale), math.ceil(info.width_px / scale))
    labels = _parcel_labels(rng, coarse_shape, spacing_px=45.0 / (mpp * scale))
    table = _parcel_table(rng, int(labels.max()) + 1)
    light = _slow_light(rng, coarse_shape, max(1, int(60 / (mpp * scale))))
    _paint_parcels(out, labels, table, scale, mpp, light)
    area_km2 = info.extent_north_m * info.extent_east_m / 1e6
    _draw_ponds(out, rng, mpp, int(6 * area_km2) + 1)
    _draw_roads(out, rng, mpp, int(2 + 3 * math.sqrt(area_km2)))
    classes = table["classes"]
    woods = _points_in_classes(rng, labels, classes, WOOD, scale, int(9000 * area_km2))
    hedges = rng.uniform((0, 0), (info.width_px, info.height_px), (int(1500 * area_km2), 2))
    _draw_trees(out, rng, mpp, np.concatenate([woods, hedges]))
    houses = _points_in_classes(rng, labels, classes, VILLAGE, scale, int(400 * area_km2))
    _draw_houses(out, rng, mpp, houses)
    _haze_and_grain(out, rng)


def _haze_and_grain(out: np.ndarray, rng: np.random.Generator) -> None:
    """Blend toward a grey haze and add sensor-like grain, band by band, as real aerial frames look."""
    grain = rng.normal(0.0, 4.0, size=(BAND_ROWS, 1031, 3))
    lift = np.clip(grain, 0, 255).astype(np.uint8)
    drop = np.clip(-grain, 0, 255).astype(np.uint8)
    for r0 in range(0, out.shape[0], BAND_ROWS):
        band = out[r0:r0 + BAND_ROWS]
        rows, width = band.shape[:2]
        reps = math.ceil(width / grain.shape[1])
        hazy = cv2.convertScaleAbs(band, alpha=1.0 - HAZE, beta=HAZE_GREY * HAZE)
        hazy = cv2.add(hazy, np.tile(lift[:rows], (1, reps, 1))[:, :width])
        band[...] = cv2.subtract(hazy, np.tile(drop[:rows], (1, reps, 1))[:, :width])


def write_world(path: Path, info: WorldInfo) -> Path:
    """Generate the world into `path` (.npy, in strips) plus its JSON sidecar, each via a temporary file and
    an atomic rename, so a reader never maps a half-written world."""
    path = Path(path)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}.npy")
    tmp_sidecar = path.with_name(path.name + f".tmp{os.getpid()}.json")
    tmp_image = path.with_name(path.name + f".tmp{os.getpid()}.rows.npy")
    try:
        image = np.lib.format.open_memmap(tmp_image, mode="w+", dtype=np.uint8,
                                          shape=(info.height_px, info.width_px, 3))
        _render_into(image, info)  # cv2 draws on whole rows; the drones read strips
        strips = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8,
                                           shape=strips_shape(info.height_px, info.width_px))
        for r0 in range(0, info.height_px, BAND_ROWS):
            _put_strips(strips, r0, image[r0:r0 + BAND_ROWS])
        strips.flush()
        del image, strips
        tmp_sidecar.write_text(json.dumps(asdict(info), indent=2) + "\n")
        os.replace(tmp, path)
        os.replace(tmp_sidecar, sidecar_path(path))
    finally:
        tmp_image.unlink(missing_ok=True)
        tmp.unlink(missing_ok=True)
        tmp_sidecar.unlink(missing_ok=True)
    return path


def sidecar_path(path: Path) -> Path:
    """Where a world's JSON sidecar lives."""
    return Path(path).with_suffix(".json")


def open_world(path: Path) -> tuple[World, WorldInfo]:
    """Map a world read-only (shared page cache, no copy) and read its sidecar; bad files raise ValueError."""
    path = Path(path)
    try:
        meta = json.loads(sidecar_path(path).read_text())
        info = WorldInfo(float(meta["metres_per_pixel"]), int(meta["width_px"]), int(meta["height_px"]),
                         int(meta["seed"]))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"bad world sidecar for {path}: {exc}") from exc
    try:
        strips = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot map world image {path}: {exc}") from exc
    expected = strips_shape(info.height_px, info.width_px)
    if strips.dtype != np.uint8 or strips.shape != expected:
        raise ValueError(f"world image {path} is {strips.dtype} {strips.shape}, sidecar says strips of "
                         f"{expected} uint8")
    return World(strips, info.width_px), info
