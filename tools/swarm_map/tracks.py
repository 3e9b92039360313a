"""Trajectories from the wire: Status.position is all an agent tells, so sample it for a while.

The clock and sleep are injected so a test can drive the sampler without waiting.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from protocol.models import Status

Position = tuple[float, float, float]


@dataclass
class TrackSampler:
    """Polls `fetch` (agent -> Status) every `interval_s` for `duration_s`; keeps each agent's moves."""

    fetch: Callable[[], dict[str, Status]]
    duration_s: float
    interval_s: float
    sleep: Callable[[float], None] = time.sleep
    clock: Callable[[], float] = time.monotonic
    tracks: dict[str, list[Position]] = field(default_factory=dict)
    latest: dict[str, Status] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.duration_s < 0 or self.interval_s <= 0:
            raise ValueError(f"need duration_s >= 0 and interval_s > 0, got {self.duration_s}, {self.interval_s}")

    def run(self) -> dict[str, list[Position]]:
        """Sample at least once, then until the duration is spent; the tracks, one point per move."""
        deadline = self.clock() + self.duration_s
        while True:
            self.add(self.fetch())
            if self.clock() + self.interval_s > deadline:
                return self.tracks
            self.sleep(self.interval_s)

    def add(self, statuses: dict[str, Status]) -> None:
        """Record one round of statuses; a position equal to the last one adds nothing."""
        self.latest.update(statuses)
        for agent, status in statuses.items():
            if status.position is None:
                continue
            track = self.tracks.setdefault(agent, [])
            if not track or track[-1] != status.position:
                track.append(status.position)
