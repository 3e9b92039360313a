"""The Trickle timer of RFC 6206: few transmissions while a network agrees, fast ones when it doesn't.

Pure: the clock is the `now` passed into each call and the random generator is injected, so a swarm of
timers on a fake clock is deterministic.
"""
from __future__ import annotations

import random
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TrickleParams:
    """Imin and Imax in seconds, and the redundancy constant k (consistent messages that suppress ours)."""

    imin: float = 4.0
    imax: float = 64.0
    k: int = 1

    def __post_init__(self) -> None:
        if not (self.imin > 0 and self.imax >= self.imin):
            raise ValueError(f"trickle needs 0 < imin <= imax, got imin={self.imin} imax={self.imax}")
        if self.k < 1:
            raise ValueError(f"trickle redundancy k must be >= 1, got {self.k}")


class TrickleTimer:
    """One Trickle instance (RFC 6206 section 4.2, rules 1-6); the caller transmits when told to."""

    def __init__(self, params: TrickleParams, rng: random.Random, now: float) -> None:
        self._params = params
        self._rng = rng
        self._imin, self._imax = params.imin, params.imax
        self._interval = params.imin
        self._begin_interval(now)

    def stretch(self, factor: float) -> None:
        """Imin = the configured Imin x `factor` (>= 1), and Imax at least that, from the next reset or doubling."""
        if not factor >= 1.0:
            raise ValueError(f"trickle stretch must be >= 1, got {factor}")
        self._imin = self._params.imin * factor
        self._imax = max(self._params.imax, self._imin)

    @property
    def interval(self) -> float:
        """The current interval length I, in seconds."""
        return self._interval

    def _begin_interval(self, now: float) -> None:
        """Rule 2: reset the counter and pick t uniformly in [I/2, I)."""
        self._interval_start = now
        self._counter = 0
        self._fire_at: float | None = now + self._interval * (0.5 + 0.5 * self._rng.random())

    def hear_consistent(self) -> None:
        """Rule 3: a consistent transmission was heard."""
        self._counter += 1

    def hear_inconsistent(self, now: float) -> None:
        """Rule 6: back to Imin unless already there (then the current interval goes on)."""
        if self._interval > self._imin:
            self._interval = self._imin
            self._begin_interval(now)

    def get_timer(self) -> float:
        """The next instant `handle_timer` has something to do: t, or else the end of the interval."""
        if self._fire_at is not None:
            return self._fire_at
        return self._interval_start + self._interval

    def handle_timer(self, now: float) -> bool:
        """Rules 4 and 5; True when the caller should transmit now."""
        transmit = False
        if self._fire_at is not None and now >= self._fire_at:
            self._fire_at = None
            transmit = self._counter < self._params.k
        end = self._interval_start + self._interval
        if self._fire_at is None and now >= end:
            self._interval = min(max(2.0 * self._interval, self._imin), self._imax)
            self._begin_interval(end if now - end < self._interval else now)
        return transmit
