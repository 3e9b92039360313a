"""Poses from the autopilot's own estimate: LOCAL_POSITION_NED (or GLOBAL_POSITION_INT) and ATTITUDE.

The autopilot may move its local origin (ArduPilot does on landing, when home is reset: the SITL log
jumps 544 m in 0.24 s with the vehicle at rest). Such a jump starts a new `frame` number on the poses,
so nothing interpolates or aligns across it.
"""
from __future__ import annotations

from collections import Counter
from typing import Any, Literal

import numpy as np

from .geodesy import degrees_from_e7, north_east
from .messages import Attitude, BadSample, attitude_from_message, boot_time_s, finite_fields, receive_time_s
from .pose import Pose

PositionSource = Literal["local", "global"]
Clock = Literal["autopilot", "receive"]
POSITION_MESSAGES: dict[str, str] = {"local": "LOCAL_POSITION_NED", "global": "GLOBAL_POSITION_INT"}


class AutopilotEstimator:
    """Pose per position message with the latest ATTITUDE; counts skipped samples and frame resets.

    `source="local"` reads LOCAL_POSITION_NED; `"global"` reads GLOBAL_POSITION_INT for autopilots
    that send no local position (the real ArduPlane 3.6 log): metres from the first fix, down from
    the altitude above home. One source only, since their origins differ.
    `clock="autopilot"` stamps poses with the autopilot's boot clock (exact sample times);
    `"receive"` with the time the message arrived, the clock a companion computer's frames carry.
    A position further than `reset_distance_m` from where the previous position and velocity predict
    is taken as a reset of the local frame (default 100 m: twice what a 25 m/s turn misses in a 3 s gap).
    """

    def __init__(
        self, *, source: PositionSource = "local", clock: Clock = "autopilot", reset_distance_m: float = 100.0
    ) -> None:
        if clock not in ("autopilot", "receive"):
            raise ValueError(f"clock must be 'autopilot' or 'receive', got {clock!r}")
        if source not in POSITION_MESSAGES:
            raise ValueError(f"source must be one of {sorted(POSITION_MESSAGES)}, got {source!r}")
        if not reset_distance_m > 0:
            raise ValueError(f"reset_distance_m must be > 0, got {reset_distance_m}")
        self.source = source
        self.clock = clock
        self.reset_distance_m = reset_distance_m
        self._origin: tuple[float, float] | None = None
        self.skipped: dict[str, int] = Counter()
        self.frame = 0
        self._attitude: Attitude | None = None
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None

    @property
    def origin(self) -> tuple[float, float] | None:
        """(lat, lon) in degrees of the first fix, the local origin of the "global" source."""
        return self._origin

    def update(self, msg: Any) -> Pose | None:
        """Feed any MAVLink message; returns a pose after each usable position message, else None."""
        kind = msg.get_type()
        try:
            if kind == "ATTITUDE":
                self._attitude = attitude_from_message(msg)
            elif kind == POSITION_MESSAGES[self.source]:
                return self._pose(msg)
        except BadSample as bad:
            self.skipped[bad.reason] += 1
        return None

    def _pose(self, msg: Any) -> Pose:
        position, velocity = self._local(msg) if self.source == "local" else self._global(msg)
        t = boot_time_s(msg) if self.clock == "autopilot" else receive_time_s(msg)
        attitude = self._attitude
        if attitude is None:
            raise BadSample("no_attitude")
        if self._last is not None:
            last_t, last_position, last_velocity = self._last
            if t <= last_t:
                raise BadSample("time_not_increasing", f"{t} after {last_t}")
            predicted = last_position + last_velocity * (t - last_t)
            if float(np.linalg.norm(position - predicted)) > self.reset_distance_m:
                self.frame += 1
        self._last = (t, position, velocity)
        north, east, down = position.tolist()
        return Pose(t, north, east, down, attitude.roll, attitude.pitch, attitude.yaw, frame=self.frame)

    @staticmethod
    def _local(msg: Any) -> tuple[np.ndarray, np.ndarray]:
        x, y, z, vx, vy, vz = finite_fields(msg, ("x", "y", "z", "vx", "vy", "vz"))
        return np.array([x, y, z]), np.array([vx, vy, vz])

    def _global(self, msg: Any) -> tuple[np.ndarray, np.ndarray]:
        """GLOBAL_POSITION_INT: lat/lon degE7, relative_alt mm above home, vx/vy/vz cm/s (NED)."""
        lat_e7, lon_e7, alt_mm, vx, vy, vz = finite_fields(msg, ("lat", "lon", "relative_alt", "vx", "vy", "vz"))
        if lat_e7 == 0 and lon_e7 == 0:
            raise BadSample("no_fix")
        lat, lon = degrees_from_e7(lat_e7, lon_e7)
        if self._origin is None:
            self._origin = (lat, lon)
        north, east = north_east(lat, lon, self._origin)
        return np.array([north, east, -alt_mm / 1000.0]), np.array([vx, vy, vz]) / 100.0
