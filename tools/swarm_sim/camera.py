"""A drone process's simulated camera: frames of the shared world memmap at the route's true pose, paced by a clock.

`frames()` yields (image, t) like the agent's other frame sources, t on the injected clock; route time is
clock() - boot_time, the same convention as FakeAutopilot, so frames and telemetry describe one instant.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from tools.swarm_sim.render import Camera, render
from tools.swarm_sim.routes import Route
from tools.swarm_sim.world import open_world


class SimCamera:
    """Renders the world (mapped read-only, shared by every process) as seen from one route."""

    def __init__(self, world_path: Path, route: Route, camera: Camera | None = None,
                 clock: Callable[[], float] = time.monotonic, boot_time: float | None = None) -> None:
        self.world, self.info = open_world(world_path)
        self.route = route
        self.camera = camera or Camera.from_hfov()
        self.clock = clock
        self.boot_time = clock() if boot_time is None else boot_time

    def frame_at(self, route_t: float) -> np.ndarray:
        """The BGR frame at route time route_t."""
        pose = self.route.pose_at(route_t)
        return render(self.world, self.info, self.camera, pose.position, pose.roll, pose.pitch, pose.yaw)

    def frames(self, fps: float, stop: threading.Event) -> Iterator[tuple[np.ndarray, float]]:
        """(image, capture time on the clock) at `fps` until `stop` is set; a late frame is skipped, not queued."""
        if not 0 < fps <= 240:
            raise ValueError(f"fps must be in (0, 240], got {fps}")
        period = 1.0 / fps
        due = self.clock()
        while not stop.is_set():
            now = self.clock()
            if now < due:
                stop.wait(due - now)
                continue
            yield self.frame_at(now - self.boot_time), now
            due += period
            if self.clock() - due > period:
                due = self.clock() + period
