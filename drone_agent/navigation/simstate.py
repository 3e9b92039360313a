"""ArduPilot SITL's SIMSTATE (the simulator's true state) as horizontal ground truth in metres.

SIMSTATE (ardupilotmega dialect): roll/pitch/yaw in rad; xacc/yacc/zacc body specific force in m/s^2
(zacc = -9.8 at rest); x/y/zgyro in rad/s; lat/lng in degE7 (1e-7 degree). It has no altitude and
no time field, so it gives horizontal truth only, paired with other messages by stream order.
"""
from __future__ import annotations

import math
from typing import Any

from .messages import BadSample, finite_fields

EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius; flat-earth is exact to <0.1% over a few km


def simstate_latlon(msg: Any) -> tuple[float, float]:
    """(lat, lon) in degrees from a SIMSTATE message; bad fields raise BadSample."""
    if msg.get_type() != "SIMSTATE":
        raise BadSample("not_simstate", msg.get_type())
    lat_e7, lng_e7 = finite_fields(msg, ("lat", "lng"))
    lat, lon = lat_e7 * 1e-7, lng_e7 * 1e-7
    if abs(lat) > 90 or abs(lon) > 180:
        raise BadSample("out_of_range", f"SIMSTATE lat={lat}, lon={lon}")
    return lat, lon


def north_east(lat: float, lon: float, origin: tuple[float, float]) -> tuple[float, float]:
    """Metres north and east of `origin` (lat, lon in degrees), on a flat earth tangent at the origin."""
    lat0, lon0 = origin
    d_lon = (lon - lon0 + 180.0) % 360.0 - 180.0
    return math.radians(lat - lat0) * EARTH_RADIUS_M, math.radians(d_lon) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
