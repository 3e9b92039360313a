"""Seeded drone routes (lawnmower strips, loops, random waypoints) as pure functions t -> true pose.

A route is a piecewise-constant velocity through its waypoints smoothed by a Gaussian in time (width
sigma): position, velocity, acceleration and jerk then have closed forms, and the attitude is the one a
multirotor needs to produce that acceleration (thrust along body -z, heading along the course).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from drone_agent.navigation.imu import STANDARD_GRAVITY
from drone_agent.navigation.rotation import wrap_angle
from tools.swarm_sim.layout import AreaLayout, DroneArea

ROUTE_KINDS = ("lawnmower", "loop", "random")
_WINDOW = 9.0  # beyond 9 sigma, Phi is 1 or 0 to double precision
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_INV_SQRT_2 = 1.0 / math.sqrt(2.0)
_RATE_STEP_S = 1e-3
_MIN_COURSE_SPEED = 1e-3
# Draws in a row that fit no leg from a waypoint before random_waypoints gives it up. A waypoint in a
# corner, reached heading out of it, has no leg within the turn bound (a 25-drone plan hung on one).
MAX_MISSED_DRAWS = 1000


@dataclass(frozen=True)
class TruePose:
    """The true state at time t in the WORLD frame (NED metres, radians, body FRD)."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    roll: float
    pitch: float
    yaw: float
    body_rates: np.ndarray
    specific_force_body: np.ndarray


def attitude_for_acceleration(acceleration: np.ndarray, yaw: float) -> tuple[float, float]:
    """(roll, pitch) that point the thrust (body -z) along the specific force a - g, at the given heading."""
    acc = np.asarray(acceleration, dtype=np.float64).reshape(3)
    return _tilt(float(acc[0]), float(acc[1]), float(acc[2]), yaw)


def _tilt(a_n: float, a_e: float, a_d: float, yaw: float) -> tuple[float, float]:
    """attitude_for_acceleration on plain floats (the hot path: several calls per telemetry message)."""
    f_n, f_e, f_d = a_n, a_e, a_d - STANDARD_GRAVITY
    norm = math.sqrt(f_n * f_n + f_e * f_e + f_d * f_d)
    c, s = math.cos(yaw), math.sin(yaw)
    n_x = -(c * f_n + s * f_e) / norm
    n_y = -(-s * f_n + c * f_e) / norm
    return math.asin(max(-1.0, min(1.0, -n_y))), math.atan2(n_x, -f_d / norm)


@dataclass(frozen=True, eq=False)
class Route:
    """p(t) = start + sum_k dv_k * sigma * Psi((t - t_k) / sigma), Psi(z) = z*Phi(z) + phi(z); constant altitude."""

    kind: str
    start_ne: np.ndarray
    altitude_m: float
    sigma_s: float
    event_times: np.ndarray
    delta_v: np.ndarray

    def __post_init__(self) -> None:
        # Prefix sums: an event more than _WINDOW sigmas in the past contributes exactly dv_k * (t - t_k).
        times = [float(x) for x in self.event_times]
        dv = [(float(n), float(e)) for n, e in self.delta_v]
        cum_dv, cum_dvt = [(0.0, 0.0)], [(0.0, 0.0)]
        for (dn, de), tk in zip(dv, times):
            cum_dv.append((cum_dv[-1][0] + dn, cum_dv[-1][1] + de))
            cum_dvt.append((cum_dvt[-1][0] + dn * tk, cum_dvt[-1][1] + de * tk))
        object.__setattr__(self, "_times", times)
        object.__setattr__(self, "_dv", dv)
        object.__setattr__(self, "_cum_dv", cum_dv)
        object.__setattr__(self, "_cum_dvt", cum_dvt)

    @property
    def end_time(self) -> float:
        """When the drone has (practically) stopped over its last waypoint."""
        return float(self.event_times[-1] + 4 * self.sigma_s)

    def _kinematics(self, t: float) -> tuple[float, float, float, float, float, float]:
        """Horizontal position, velocity, acceleration (north, east each) at t; only events near t cost an erf."""
        sigma = self.sigma_s
        lo = bisect.bisect_left(self._times, t - _WINDOW * sigma)
        hi = bisect.bisect_right(self._times, t + _WINDOW * sigma)
        v_n, v_e = self._cum_dv[lo]
        p_n = float(self.start_ne[0]) + v_n * t - self._cum_dvt[lo][0]
        p_e = float(self.start_ne[1]) + v_e * t - self._cum_dvt[lo][1]
        a_n = a_e = 0.0
        for k in range(lo, hi):
            z = (t - self._times[k]) / sigma
            pdf = math.exp(-0.5 * z * z) * _INV_SQRT_2PI
            cdf = 0.5 * (1.0 + math.erf(z * _INV_SQRT_2))
            d_n, d_e = self._dv[k]
            psi = sigma * (z * cdf + pdf)
            p_n, p_e = p_n + d_n * psi, p_e + d_e * psi
            v_n, v_e = v_n + d_n * cdf, v_e + d_e * cdf
            a_n, a_e = a_n + d_n * pdf / sigma, a_e + d_e * pdf / sigma
        return p_n, p_e, v_n, v_e, a_n, a_e

    def track(self, times: np.ndarray) -> np.ndarray:
        """True world NED positions (T, 3) at many times, for plots and coverage."""
        rows = [self._kinematics(float(t))[:2] for t in np.asarray(times, dtype=np.float64).reshape(-1)]
        return np.column_stack([np.array(rows).reshape(-1, 2), np.full(len(rows), -self.altitude_m)])

    def _course(self, t: float, v_n: float, v_e: float) -> float:
        """Heading along the velocity; at (near) rest, the heading of the first or last leg."""
        if math.hypot(v_n, v_e) > _MIN_COURSE_SPEED:
            return math.atan2(v_e, v_n)
        leg = self._dv[0] if t < self._times[0] else (-self._dv[-1][0], -self._dv[-1][1])
        return math.atan2(leg[1], leg[0])

    def _attitude(self, t: float) -> tuple[float, float, float]:
        """(roll, pitch, yaw) at t."""
        _, _, v_n, v_e, a_n, a_e = self._kinematics(t)
        yaw = self._course(t, v_n, v_e)
        return (*_tilt(a_n, a_e, 0.0, yaw), yaw)

    def pose_at(self, t: float) -> TruePose:
        """The true pose at time t (seconds from the route's clock origin)."""
        if not math.isfinite(t):
            raise ValueError(f"time must be finite, got {t}")
        p_n, p_e, v_n, v_e, a_n, a_e = self._kinematics(t)
        yaw = self._course(t, v_n, v_e)
        roll, pitch = _tilt(a_n, a_e, 0.0, yaw)
        r0, p0, y0 = self._attitude(t - _RATE_STEP_S)
        r1, p1, y1 = self._attitude(t + _RATE_STEP_S)
        d_roll = (r1 - r0) / (2 * _RATE_STEP_S)
        d_pitch = (p1 - p0) / (2 * _RATE_STEP_S)
        d_yaw = wrap_angle(y1 - y0) / (2 * _RATE_STEP_S)
        sr, cr = math.sin(roll), math.cos(roll)
        sp, cp = math.sin(pitch), math.cos(pitch)
        rates = np.array([d_roll - d_yaw * sp, d_pitch * cr + d_yaw * sr * cp, -d_pitch * sr + d_yaw * cr * cp])
        # The attitude puts body z along -(a - g), so the accelerometer feels thrust only: (0, 0, -|a - g|).
        thrust = math.sqrt(a_n * a_n + a_e * a_e + STANDARD_GRAVITY ** 2)
        return TruePose(t, np.array([p_n, p_e, -self.altitude_m]), np.array([v_n, v_e, 0.0]),
                        np.array([a_n, a_e, 0.0]), roll, pitch, yaw, rates, np.array([0.0, 0.0, -thrust]))


def route_through(kind: str, waypoints: np.ndarray, speed: float, altitude_m: float,
                  sigma_s: float = 2.5) -> Route:
    """A route that hovers at the first waypoint, flies the legs at `speed`, and stops at the last one."""
    pts = np.asarray(waypoints, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
        raise ValueError("waypoints must be a finite (n >= 2, 2) array")
    if not (0 < speed <= 30 and 5 <= altitude_m <= 500 and 0.2 <= sigma_s <= 20):
        raise ValueError(f"speed {speed}, altitude {altitude_m} or sigma {sigma_s} out of range")
    legs = np.diff(pts, axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    keep = lengths > 1e-6
    legs, lengths = legs[keep], lengths[keep]
    if len(legs) == 0:
        raise ValueError("waypoints must not all coincide")
    velocities = legs / lengths[:, None] * speed
    times = 3 * sigma_s + np.concatenate([[0.0], np.cumsum(lengths / speed)])
    delta_v = np.diff(np.vstack([np.zeros(2), velocities, np.zeros(2)]), axis=0)
    return Route(kind, pts[0].copy(), float(altitude_m), float(sigma_s), times, delta_v)


def perimeter_lap(area: DroneArea, start_fraction: float, clockwise: bool) -> np.ndarray:
    """One lap along the area's edges (the ground it shares with its neighbours) and back to its start.

    The start lies start_fraction of the way round, clockwise from the south-west corner.
    """
    n0, n1, e0, e1 = area.north_min, area.north_max, area.east_min, area.east_max
    corners = np.array([(n0, e0), (n1, e0), (n1, e1), (n0, e1)])  # clockwise seen from above (north up)
    sides = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
    along = (start_fraction % 1.0) * float(sides.sum())
    side = min(int(np.searchsorted(np.cumsum(sides), along, side="right")), 3)
    into = (along - float(sides[:side].sum())) / sides[side]
    start = corners[side] + into * (corners[(side + 1) % 4] - corners[side])
    steps = range(1, 5) if clockwise else range(0, -4, -1)
    return np.vstack([start, *(corners[(side + k) % 4] for k in steps), start])


def lawnmower_waypoints(area: DroneArea, spacing_m: float, along_north: bool) -> np.ndarray:
    """Strips across the whole area (edges included, so neighbours' footprints overlap), boustrophedon order."""
    height = area.north_max - area.north_min
    width = area.east_max - area.east_min
    across_len = width if along_north else height
    n_strips = max(2, math.ceil(across_len / spacing_m) + 1)
    offsets = np.linspace(0.0, across_len, n_strips)
    points = []
    for i, off in enumerate(offsets):
        ends = [0.0, height if along_north else width]
        if i % 2:
            ends.reverse()
        for along in ends:
            if along_north:
                points.append((area.north_min + along, area.east_min + off))
            else:
                points.append((area.north_min + off, area.east_min + along))
    return np.array(points)


def random_waypoints(area: DroneArea, rng: np.random.Generator, length_m: float, start: np.ndarray | None = None,
                     edge_band_m: float | None = None, heading: float | None = None,
                     max_turn_rad: float = math.radians(120), min_leg_m: float = 40.0) -> np.ndarray:
    """Random points in the area (within edge_band_m of an edge if given) with bounded turns, from `start`.

    `heading` (radians from north) is the course the drone arrives with, so the first turn is bounded too.
    A waypoint with no leg onward (after MAX_MISSED_DRAWS draws) is dropped and the one before redrawn.
    """
    lo = np.array([area.north_min, area.east_min])
    hi = np.array([area.north_max, area.east_max])

    def draw() -> np.ndarray:
        point = rng.uniform(lo, hi)
        if edge_band_m is None:
            return point
        gaps = np.concatenate([point - lo, hi - point])  # to the south, west, north and east edges
        side = int(np.argmin(gaps))
        axis, inward = side % 2, (1.0 if side < 2 else -1.0)
        point[axis] = (lo if side < 2 else hi)[axis] + inward * min(float(rng.uniform(0.0, edge_band_m)), gaps[side])
        return point

    points = [draw() if start is None else np.asarray(start, dtype=np.float64)]
    headings = [heading]  # the course on arrival at each point
    total, misses = 0.0, 0
    while total < length_m:
        candidate = draw()
        leg = candidate - points[-1]
        leg_len = float(np.linalg.norm(leg))
        new_heading = math.atan2(leg[1], leg[0])
        if leg_len < min_leg_m or (headings[-1] is not None
                                   and abs(wrap_angle(new_heading - headings[-1])) > max_turn_rad):
            misses += 1
            if misses == MAX_MISSED_DRAWS:  # a dead end (a corner reached heading out of it): step back
                if len(points) == 1:
                    raise ValueError(f"no waypoint of {area} is a leg of {min_leg_m:g} m or more within "
                                     f"{math.degrees(max_turn_rad):g} deg of the start's heading")
                total -= float(np.linalg.norm(points[-1] - points[-2]))
                points.pop()
                headings.pop()
                misses = 0
            continue
        points.append(candidate)
        headings.append(new_heading)
        total += leg_len
        misses = 0
    return np.array(points)


def _path_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def _laps_to_length(lap: np.ndarray, length_m: float) -> np.ndarray:
    """Fly a closed lap again and again, the same way round (turning back would flip the heading on the spot)."""
    laps = math.ceil(length_m / max(_path_length(lap), 1e-9))
    return np.vstack([lap, *[lap[1:]] * max(0, laps - 1)])


def _strips_from(area: DroneArea, corner: np.ndarray, spacing_m: float, along_north: bool) -> np.ndarray:
    """lawnmower_waypoints mirrored so that the strips start at the given corner of the area."""
    strips = lawnmower_waypoints(area, spacing_m, along_north)
    low, high = np.array([area.north_min, area.east_min]), np.array([area.north_max, area.east_max])
    return np.where(np.isclose(corner, low), strips, low + high - strips)


def _criss_cross(area: DroneArea, lap: np.ndarray, spacing_m: float, along_north: bool, length_m: float) -> np.ndarray:
    """After the lap, strips along one axis then the other, each set from the corner where the last one ended.

    Switching axis at a corner is a quarter turn; repeating the same strips backwards would be a half turn.
    """
    points = [lap]
    total = _path_length(lap)
    while total < length_m:
        strips = _strips_from(area, points[-1][-1], spacing_m, along_north)
        points.append(strips[1:])
        total += _path_length(strips)
        along_north = not along_north
    return np.vstack(points)


def route_for_area(area: DroneArea, kind: str, rng: np.random.Generator, duration_s: float,
                   speed: float, altitude_m: float, hfov_deg: float = 70.0) -> Route:
    """A lap of the area's edges first (the ground shared with the neighbours), then the kind's pattern, for duration_s.

    loop: more laps the same way round; lawnmower: strips across the area from the lap's corner (the outer
    strips on two edges), then across the other way; random: random waypoints within a quarter footprint of
    an edge, so the neighbours keep seeing it. Every waypoint is in the area, so the smoothed route stays on
    its own ground, and no turn is sharper than random_waypoints' bound, so the heading never flips on the spot.
    """
    if kind not in ROUTE_KINDS:
        raise ValueError(f"unknown route kind {kind!r}, expected one of {ROUTE_KINDS}")
    length = speed * duration_s
    footprint = 2 * altitude_m * math.tan(math.radians(hfov_deg) / 2)
    if kind == "lawnmower":
        along_north = bool(rng.random() < 0.5)
        corner = np.array([area.north_min, area.east_min]) + (rng.random(2) < 0.5) * np.array(
            [area.north_max - area.north_min, area.east_max - area.east_min])
        first_strip = _strips_from(area, corner, 0.6 * footprint, along_north)[:2]
        # The lap leaves along the first strip's edge, so it comes back along the other edge: a quarter turn.
        lap = perimeter_lap(area, _corner_fraction(area, corner), _clockwise_along(area, first_strip))
        waypoints = _criss_cross(area, lap, 0.6 * footprint, along_north, length)
    elif kind == "loop":
        waypoints = _laps_to_length(perimeter_lap(area, float(rng.random()), bool(rng.random() < 0.5)), length)
    else:
        lap = perimeter_lap(area, float(rng.random()), bool(rng.random() < 0.5))
        rest = max(length - _path_length(lap), 1.0)
        last_leg = lap[-1] - lap[-2]
        heading = math.atan2(float(last_leg[1]), float(last_leg[0]))
        band = 0.25 * footprint
        waypoints = np.vstack([lap, random_waypoints(area, rng, rest, start=lap[-1], edge_band_m=band,
                                                     heading=heading)[1:]])
    return route_through(kind, waypoints, speed, altitude_m)


def _clockwise_along(area: DroneArea, leg: np.ndarray) -> bool:
    """Whether a leg along one of the area's edges runs clockwise round it (seen from above, north up)."""
    centre = np.array(area.centre)
    offset, step = leg[0] - centre, leg[1] - leg[0]
    return bool(offset[0] * step[1] - offset[1] * step[0] > 0)


def _corner_fraction(area: DroneArea, corner: np.ndarray) -> float:
    """Where a corner of the area lies on perimeter_lap's clockwise scale (0 south-west, 0.25 per side of a square)."""
    n0, e0 = area.north_min, area.east_min
    height, width = area.north_max - n0, area.east_max - e0
    north_side, east_side = bool(corner[0] > n0 + 0.5 * height), bool(corner[1] > e0 + 0.5 * width)
    along = {(False, False): 0.0, (True, False): height, (True, True): height + width,
             (False, True): 2 * height + width}[(north_side, east_side)]
    return along / (2 * (height + width))


def assign_routes(layout: AreaLayout, seed: int, duration_s: float,
                  altitude_range_m: tuple[float, float] = (80.0, 100.0),
                  speed_range: tuple[float, float] = (5.0, 12.0)) -> list[Route]:
    """One seeded route per area, kinds in turn, with its own altitude and speed; edges overlap neighbours.

    Altitudes stay within a survey band (footprints 112-140 m): a landmark's descriptor is its whole frame's
    colour histogram, so neighbours only recognise common ground when they see it at a similar scale.
    """
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    rng = np.random.default_rng(seed)
    routes = []
    for area in layout.areas:
        kind = ROUTE_KINDS[area.index % len(ROUTE_KINDS)]
        altitude = float(rng.uniform(*altitude_range_m))
        speed = float(rng.uniform(*speed_range))
        routes.append(route_for_area(area, kind, rng, duration_s, speed, altitude))
    return routes
