"""A drone's pose in its local NED frame, and a bounded history that answers "where was I at time t"."""
from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .rotation import body_to_ned, lerp_angle, rotation_angle

# Two samples whose attitudes differ by more than this are not interpolated: the attitude in between
# is unknown (an estimator's yaw reset, a heading flipped at a stop). The real logs' largest step at
# their position rate is 33 deg in 0.24 s (SITL VTOL); a flip of 180 deg between 20 Hz samples put
# a simulated landmark 100 m off.
MAX_ROTATION_STEP_RAD = math.radians(45.0)


@dataclass(frozen=True, slots=True)
class Pose:
    """Time (s, autopilot clock), NED position (m, local frame) and ZYX attitude (rad, body FRD).

    `frame` counts the autopilot's local-frame resets: poses of different frames are not comparable.
    """

    time: float
    north: float
    east: float
    down: float
    roll: float
    pitch: float
    yaw: float
    frame: int = 0

    @property
    def position(self) -> np.ndarray:
        """NED position as a float64 array of shape (3,)."""
        return np.array([self.north, self.east, self.down])


class PoseEstimator(Protocol):
    """What the agent needs from any estimator: feed MAVLink messages, get poses, read skip counts."""

    skipped: dict[str, int]

    def update(self, msg: Any) -> Pose | None: ...


class PoseOutOfRange(LookupError):
    """No pose for the asked time: outside the history held, or across a reset of the local frame."""

    def __init__(self, t: float, span: tuple[float, float] | None, why: str = "") -> None:
        held = "nothing" if span is None else f"[{span[0]:.3f}, {span[1]:.3f}] s"
        super().__init__(f"no pose at t={t:.3f} s: " + (why or f"history holds {held}"))
        self.t = t
        self.span = span


class PoseHistory:
    """The last `capacity` poses in time order; interpolates the pose at a frame's capture time.

    Position is linear in time, angles follow the shorter arc. A pose that does not move time forward
    is refused (counted in `rejected`), because the interpolation needs strictly increasing times.
    Between two poses whose attitudes differ by more than `max_rotation_step_rad` there is no answer.
    """

    def __init__(self, capacity: int = 2048, max_rotation_step_rad: float = MAX_ROTATION_STEP_RAD) -> None:
        if capacity < 2:
            raise ValueError(f"capacity must be >= 2, got {capacity}")
        if not 0 < max_rotation_step_rad <= math.pi:
            raise ValueError(f"max_rotation_step_rad must be in (0, pi], got {max_rotation_step_rad}")
        self.max_rotation_step_rad = max_rotation_step_rad
        self._poses: deque[Pose] = deque(maxlen=capacity)
        self._times: deque[float] = deque(maxlen=capacity)
        self.rejected = 0

    def __len__(self) -> int:
        return len(self._poses)

    def add(self, pose: Pose) -> bool:
        """Append a pose newer than the newest held; False (and counted) if it is not newer or not finite."""
        if not math.isfinite(pose.time) or (self._times and pose.time <= self._times[-1]):
            self.rejected += 1
            return False
        self._poses.append(pose)
        self._times.append(pose.time)
        return True

    def span(self) -> tuple[float, float] | None:
        """(oldest, newest) time held, or None when empty."""
        return (self._times[0], self._times[-1]) if self._times else None

    def at(self, t: float) -> Pose:
        """The pose at time t, interpolated between the two held poses around it; PoseOutOfRange if outside."""
        span = self.span()
        if span is None or not (span[0] <= t <= span[1]):
            raise PoseOutOfRange(t, span)
        i = bisect.bisect_left(self._times, t)
        after = self._poses[i]
        if after.time == t:
            return after
        before = self._poses[i - 1]
        if before.frame != after.frame:
            raise PoseOutOfRange(t, span, f"the local frame was reset between {before.time:.3f} and {after.time:.3f} s")
        turn = rotation_angle(_attitude(before), _attitude(after))
        if turn > self.max_rotation_step_rad:
            raise PoseOutOfRange(t, span, f"the attitude turned {math.degrees(turn):.1f} deg between "
                                 f"{before.time:.3f} and {after.time:.3f} s: too far to interpolate")
        f = (t - before.time) / (after.time - before.time)
        return Pose(
            time=t,
            north=before.north + f * (after.north - before.north),
            east=before.east + f * (after.east - before.east),
            down=before.down + f * (after.down - before.down),
            roll=lerp_angle(before.roll, after.roll, f),
            pitch=lerp_angle(before.pitch, after.pitch, f),
            yaw=lerp_angle(before.yaw, after.yaw, f),
            frame=before.frame,
        )


def _attitude(pose: Pose) -> np.ndarray:
    return body_to_ned(pose.roll, pose.pitch, pose.yaw)
