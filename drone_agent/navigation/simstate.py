"""ArduPilot SITL's SIMSTATE (the simulator's true state) as horizontal ground truth.

SIMSTATE (ardupilotmega dialect): roll/pitch/yaw in rad; xacc/yacc/zacc body specific force in m/s^2
(zacc = -9.8 at rest); x/y/zgyro in rad/s; lat/lng in degE7 (1e-7 degree). It has no altitude and
no time field, so it gives horizontal truth only, paired with other messages by stream order.
"""
from __future__ import annotations

from typing import Any

from .geodesy import degrees_from_e7
from .messages import BadSample, finite_fields


def simstate_latlon(msg: Any) -> tuple[float, float]:
    """(lat, lon) in degrees from a SIMSTATE message; bad fields raise BadSample."""
    if msg.get_type() != "SIMSTATE":
        raise BadSample("not_simstate", msg.get_type())
    return degrees_from_e7(*finite_fields(msg, ("lat", "lng")))
