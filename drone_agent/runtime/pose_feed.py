"""Poses on the host clock: MAVLink batches in, "where was I when this frame was taken" out.

Estimators stamp poses with the autopilot's own clock (boot time); frames are stamped by the host.
The offset between the two is the smallest (receive time - sample time) seen recently: link latency
only ever adds to it, so the minimum over a window is the best estimate, and a reboot of the
autopilot (its clock jumps back) simply resets the window. Poses are kept on the autopilot's clock
and a frame's time is converted at lookup, so poses received late (a backlog read at start-up)
are placed by the best offset known when they are used, not by the one known when they arrived.
"""
from __future__ import annotations

import dataclasses
from collections import Counter, deque
from collections.abc import Iterable
from typing import Any

from drone_agent.navigation.pose import Pose, PoseEstimator, PoseHistory, PoseOutOfRange

# Small gaps between a frame and the newest pose are bridged by holding the newest pose.
DEFAULT_HOLD_S = 0.25


class ClockOffset:
    """host_time - autopilot_time, as the minimum over the last `window` samples."""

    def __init__(self, window: int = 256) -> None:
        self._offsets: deque[float] = deque(maxlen=window)
        self._last_sample = float("-inf")
        self.resets = 0

    def observe(self, sample_time: float, host_time: float) -> bool:
        """Fold in one message's sample time and the host time it was received (or logged) at.

        True when the autopilot's clock went back (a reboot): earlier offsets no longer apply.
        """
        reset = sample_time < self._last_sample - 1.0
        if reset:
            self._offsets.clear()
            self.resets += 1
        self._last_sample = sample_time
        self._offsets.append(host_time - sample_time)
        return reset

    @property
    def value(self) -> float | None:
        """The offset, or None before the first sample."""
        return min(self._offsets) if self._offsets else None


class PoseFeed:
    """Feeds an estimator and keeps the poses it makes, re-stamped on the host clock."""

    def __init__(self, estimator: PoseEstimator, capacity: int = 4096, hold_s: float = DEFAULT_HOLD_S) -> None:
        self.estimator = estimator
        self.capacity = capacity
        self.history = PoseHistory(capacity)  # on the autopilot's clock
        self.clock = ClockOffset()
        self.hold_s = hold_s
        self.skipped: Counter[str] = Counter()
        self.messages = 0

    def feed(self, messages: Iterable[Any]) -> int:
        """Run a batch through the estimator; the number of poses added.

        The clock is observed on the messages that made a pose, so other systems on the link (a
        ground station, a companion computer) with clocks of their own cannot disturb it.
        """
        added = 0
        for msg in messages:
            self.messages += 1
            pose = self.estimator.update(msg)
            if pose is None:
                continue
            host_time = getattr(msg, "_timestamp", None)
            if not isinstance(host_time, float):
                self.skipped["no_clock"] += 1
                continue
            if self.clock.observe(pose.time, host_time):
                self.history = PoseHistory(self.capacity)
            if self.history.add(pose):
                added += 1
        return added

    def span(self) -> tuple[float, float] | None:
        """(oldest, newest) pose time held, on the host clock; None before the first pose."""
        span, offset = self.history.span(), self.clock.value
        if span is None or offset is None:
            return None
        return span[0] + offset, span[1] + offset

    def at(self, t: float) -> Pose:
        """The pose at host time t; just past the newest pose the newest one is held. Raises PoseOutOfRange."""
        offset = self.clock.value
        if offset is None:
            raise PoseOutOfRange(t, None, "no pose received yet")
        local_t = t - offset
        span = self.history.span()
        if span is not None and span[1] < local_t <= span[1] + self.hold_s:
            local_t = span[1]
        return dataclasses.replace(self.history.at(local_t), time=t)
