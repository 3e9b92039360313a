"""Poses from the autopilot's own estimate: LOCAL_POSITION_NED for position, ATTITUDE for attitude.

The autopilot may move its local origin (ArduPilot does on landing, when home is reset: the SITL log
jumps 544 m in 0.24 s with the vehicle at rest). Such a jump starts a new `frame` number on the poses,
so nothing interpolates or aligns across it.
"""
from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from .messages import Attitude, BadSample, attitude_from_message, boot_time_s, finite_fields
from .pose import Pose


class AutopilotEstimator:
    """Pose per LOCAL_POSITION_NED with the latest ATTITUDE; counts skipped samples and frame resets.

    A position further than `reset_distance_m` from where the previous position and velocity predict
    is taken as a reset of the local frame (default 100 m: twice what a 25 m/s turn misses in a 3 s gap).
    """

    def __init__(self, *, reset_distance_m: float = 100.0) -> None:
        if not reset_distance_m > 0:
            raise ValueError(f"reset_distance_m must be > 0, got {reset_distance_m}")
        self.reset_distance_m = reset_distance_m
        self.skipped: dict[str, int] = Counter()
        self.frame = 0
        self._attitude: Attitude | None = None
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None

    def update(self, msg: Any) -> Pose | None:
        """Feed any MAVLink message; returns a pose after each usable LOCAL_POSITION_NED, else None."""
        kind = msg.get_type()
        try:
            if kind == "ATTITUDE":
                self._attitude = attitude_from_message(msg)
            elif kind == "LOCAL_POSITION_NED":
                return self._pose(msg)
        except BadSample as bad:
            self.skipped[bad.reason] += 1
        return None

    def _pose(self, msg: Any) -> Pose:
        x, y, z, vx, vy, vz = finite_fields(msg, ("x", "y", "z", "vx", "vy", "vz"))
        t = boot_time_s(msg)
        attitude = self._attitude
        if attitude is None:
            raise BadSample("no_attitude")
        position, velocity = np.array([x, y, z]), np.array([vx, vy, vz])
        if self._last is not None:
            last_t, last_position, last_velocity = self._last
            if t <= last_t:
                raise BadSample("time_not_increasing", f"{t} after {last_t}")
            predicted = last_position + last_velocity * (t - last_t)
            if float(np.linalg.norm(position - predicted)) > self.reset_distance_m:
                self.frame += 1
        self._last = (t, position, velocity)
        return Pose(t, x, y, z, attitude.roll, attitude.pitch, attitude.yaw, frame=self.frame)
