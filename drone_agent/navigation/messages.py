"""Reading MAVLink message fields defensively: finite numbers, the autopilot's clock, the attitude.

Messages are duck-typed (anything with `get_type()` and the named fields), so this package needs no
pymavlink import and stays pure; a sensor's bad value raises `BadSample` with a reason code.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol


class MavlinkMessage(Protocol):
    """What the estimators need from a pymavlink message object."""

    def get_type(self) -> str: ...


class BadSample(ValueError):
    """A sensor message that cannot be used; `reason` is a short code for the skip counter."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def finite_fields(msg: Any, names: tuple[str, ...]) -> tuple[float, ...]:
    """The named fields as floats; missing or non-numeric -> 'malformed', NaN/inf -> 'non_finite'."""
    values = []
    for name in names:
        raw = getattr(msg, name, None)
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise BadSample("malformed", f"{msg.get_type()}.{name}={raw!r}")
        value = float(raw)
        if not math.isfinite(value):
            raise BadSample("non_finite", f"{msg.get_type()}.{name}={raw!r}")
        values.append(value)
    return tuple(values)


def boot_time_s(msg: Any) -> float:
    """The autopilot's own sample time in seconds (time_usec or time_boot_ms), not the receive time.

    Telemetry reaches the ground in bursts (the SITL log has several messages per host time stamp),
    so integration steps and pose times use the sender's clock.
    """
    if hasattr(msg, "time_usec"):
        (usec,) = finite_fields(msg, ("time_usec",))
        return usec * 1e-6
    (ms,) = finite_fields(msg, ("time_boot_ms",))
    return ms * 1e-3


def receive_time_s(msg: Any) -> float:
    """When the message reached the ground: pymavlink's `_timestamp` (host clock, or a .tlog's record).

    Frames are stamped on the host clock, and an autopilot's boot clock cannot always be mapped to
    it (the real ArduPlane log's boot time runs over 20x faster than its record stamps in places).
    """
    stamp = getattr(msg, "_timestamp", None)
    if isinstance(stamp, bool) or not isinstance(stamp, (int, float)) or not math.isfinite(stamp):
        raise BadSample("no_receive_time", f"{msg.get_type()}._timestamp={stamp!r}")
    return float(stamp)


@dataclass(frozen=True, slots=True)
class Attitude:
    """ATTITUDE: autopilot time (s) and roll, pitch, yaw in radians (body FRD relative to NED)."""

    time: float
    roll: float
    pitch: float
    yaw: float


def attitude_from_message(msg: Any) -> Attitude:
    """An `Attitude` from an ATTITUDE message; bad fields raise `BadSample`."""
    roll, pitch, yaw = finite_fields(msg, ("roll", "pitch", "yaw"))
    if max(abs(roll), abs(pitch), abs(yaw)) > 4.0 * math.pi:
        raise BadSample("out_of_range", f"ATTITUDE angles {roll}, {pitch}, {yaw} rad")
    return Attitude(boot_time_s(msg), roll, pitch, yaw)
