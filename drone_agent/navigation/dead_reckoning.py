"""The paper's IMU dead reckoning (its steps 1-6, per axis) on MAVLink acceleration.

Body specific force (FRD) is rotated into NED with the latest ATTITUDE and gravity is added back
(a resting IMU reads -g on its z axis), so what is integrated is the true acceleration. Each reading
is held over the interval up to the next one, which is exact for piecewise-constant acceleration.
"""
from __future__ import annotations

from collections import Counter
from typing import Any, Literal

import numpy as np

from .imu import IMU_TYPES, MILLI_G, STANDARD_GRAVITY, ImuSample, imu_sample
from .messages import Attitude, BadSample, attitude_from_message
from .pose import Pose
from .rotation import body_to_ned

Mode = Literal["correct", "paper"]
GRAVITY_NED = np.array([0.0, 0.0, STANDARD_GRAVITY])


def integrate_step(
    position: np.ndarray, velocity: np.ndarray, accel: np.ndarray, dt: float, mode: Mode
) -> tuple[np.ndarray, np.ndarray]:
    """One step under constant acceleration: (new position, new velocity).

    "correct": P += V*t + A*t^2/2 with V from before the step. "paper": the paper's step 4 uses the
    already-updated V, which adds A*t^2 per step (1.5*A*t^2 instead of 0.5*A*t^2 from rest).
    """
    new_velocity = velocity + accel * dt
    used_velocity = new_velocity if mode == "paper" else velocity
    return position + used_velocity * dt + 0.5 * accel * dt * dt, new_velocity


class DeadReckoning:
    """Position from double integration of one IMU, oriented by ATTITUDE; counts every skipped sample.

    `sensor` picks one IMU (e.g. "RAW_IMU[0]" or "HIGHRES_IMU"); None locks onto the first one seen,
    since an autopilot often streams two IMUs whose interleaved samples must not both be integrated.
    A gap longer than `max_step_s` is not integrated across: position and velocity are held.
    """

    def __init__(
        self,
        *,
        mode: Mode = "correct",
        sensor: str | None = None,
        raw_imu_scale: float = MILLI_G,
        position: tuple[float, float, float] = (0.0, 0.0, 0.0),
        velocity: tuple[float, float, float] = (0.0, 0.0, 0.0),
        max_step_s: float = 1.0,
    ) -> None:
        if mode not in ("correct", "paper"):
            raise ValueError(f"mode must be 'correct' or 'paper', got {mode!r}")
        if not max_step_s > 0:
            raise ValueError(f"max_step_s must be > 0, got {max_step_s}")
        self.mode: Mode = mode
        self.sensor = sensor
        self.raw_imu_scale = raw_imu_scale
        self.max_step_s = max_step_s
        self.position = np.array(position, dtype=float)
        self.velocity = np.array(velocity, dtype=float)
        self.skipped: dict[str, int] = Counter()
        self.samples_used = 0
        self._attitude: Attitude | None = None
        self._last_time: float | None = None
        self._last_accel_ned: np.ndarray | None = None

    def update(self, msg: Any) -> Pose | None:
        """Feed any MAVLink message; returns the new pose after an IMU sample, else None."""
        kind = msg.get_type()
        try:
            if kind == "ATTITUDE":
                self._attitude = attitude_from_message(msg)
                return None
            if kind not in IMU_TYPES:
                return None
            return self._integrate(imu_sample(msg, self.raw_imu_scale))
        except BadSample as bad:
            self.skipped[bad.reason] += 1
            return None

    def _integrate(self, sample: ImuSample) -> Pose | None:
        if self.sensor is None:
            self.sensor = sample.sensor
        if sample.sensor != self.sensor:
            raise BadSample("other_sensor", sample.sensor)
        attitude = self._attitude
        if attitude is None:
            raise BadSample("no_attitude")
        accel_ned = body_to_ned(attitude.roll, attitude.pitch, attitude.yaw) @ sample.accel + GRAVITY_NED
        last_time, last_accel = self._last_time, self._last_accel_ned
        if last_time is not None and last_accel is not None:
            dt = sample.time - last_time
            if dt <= 0:
                raise BadSample("time_not_increasing", f"{sample.time} after {last_time}")
            if dt > self.max_step_s:
                self.skipped["gap"] += 1
            else:
                self.position, self.velocity = integrate_step(self.position, self.velocity, last_accel, dt, self.mode)
        self._last_time, self._last_accel_ned = sample.time, accel_ned
        self.samples_used += 1
        north, east, down = self.position.tolist()
        return Pose(sample.time, north, east, down, attitude.roll, attitude.pitch, attitude.yaw)
