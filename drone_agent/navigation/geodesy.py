"""Latitude/longitude to local metres: flat earth tangent at an origin, enough over a few km."""
from __future__ import annotations

import math

from .messages import BadSample

EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius; flat-earth error < 0.1% over a few km


def degrees_from_e7(lat_e7: float, lon_e7: float) -> tuple[float, float]:
    """MAVLink's degE7 integers as degrees; impossible values raise BadSample('out_of_range')."""
    lat, lon = lat_e7 * 1e-7, lon_e7 * 1e-7
    if abs(lat) > 90 or abs(lon) > 180:
        raise BadSample("out_of_range", f"lat={lat}, lon={lon}")
    return lat, lon


def north_east(lat: float, lon: float, origin: tuple[float, float]) -> tuple[float, float]:
    """Metres north and east of `origin` (lat, lon in degrees)."""
    lat0, lon0 = origin
    d_lon = (lon - lon0 + 180.0) % 360.0 - 180.0
    north = math.radians(lat - lat0) * EARTH_RADIUS_M
    east = math.radians(d_lon) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return north, east
