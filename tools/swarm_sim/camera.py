"""A drone process's simulated camera: frames of the shared world memmap at the route's true pose, paced by a clock.

`frames()` yields (image, t) like the agent's other frame sources, t on the injected clock; route time is
clock() - boot_time, the same convention as FakeAutopilot, so frames and telemetry describe one instant.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np

from tools.swarm_sim.render import Camera, render
from tools.swarm_sim.routes import Route
from tools.swarm_sim.world import open_world


RELEASE_EVERY = 8  # frames between releases of the world's pages


class SimCamera:
    """Renders the world (mapped read-only, shared by every process) as seen from one route."""

    def __init__(self, world_path: Path, route: Route, camera: Camera | None = None,
                 clock: Callable[[], float] = time.monotonic, boot_time: float | None = None,
                 exposure_jitter: float = 0.05, seed: int = 0) -> None:
        if not 0.0 <= exposure_jitter < 0.5:
            raise ValueError(f"exposure_jitter must be in [0, 0.5), got {exposure_jitter}")
        self.world, self.info = open_world(world_path)
        self.exposure_jitter = exposure_jitter
        self._phases = np.random.default_rng(seed).uniform(0.0, 2 * math.pi, 2)
        self.route = route
        self.camera = camera or Camera.from_hfov()
        self.clock = clock
        self.boot_time = clock() if boot_time is None else boot_time
        self._rendered = 0
        self.skipped = 0  # frames not rendered because the agent could not have taken them

    def exposure_gain(self, route_t: float) -> float:
        """A slowly wandering auto-exposure gain (1 +- exposure_jitter): real frames of one place differ a little."""
        wave = math.sin(2 * math.pi * route_t / 17.0 + self._phases[0]) + math.sin(
            2 * math.pi * route_t / 41.0 + self._phases[1])
        return 1.0 + 0.5 * self.exposure_jitter * wave

    def frame_at(self, route_t: float) -> np.ndarray:
        """The BGR frame at route time route_t, with the exposure gain of that instant."""
        self._rendered += 1
        if self._rendered % RELEASE_EVERY == 0:
            self.world.release()
        pose = self.route.pose_at(route_t)
        frame = render(self.world, self.info, self.camera, pose.position, pose.roll, pose.pitch, pose.yaw)
        if self.exposure_jitter == 0.0:
            return frame
        return cv2.convertScaleAbs(frame, alpha=self.exposure_gain(route_t))

    def frames(self, fps: float, stop: threading.Event,
               wanted: Callable[[], bool] = lambda: True) -> Iterator[tuple[np.ndarray, float]]:
        """(image, capture time on the clock) at `fps` until `stop` is set; a late frame is skipped, not queued.

        A frame is rendered only if `wanted()` says the agent can take it: with its buffer full, the
        agent would drop a frame for it anyway. It takes as many frames as before (as fast as it
        can); when it lags it misses the newest frames instead of the oldest buffered one. At 50
        drones on 2 cores a drone rendered 304 frames to use 118; now it renders about 105 for 95.
        """
        if not 0 < fps <= 240:
            raise ValueError(f"fps must be in (0, 240], got {fps}")
        period = 1.0 / fps
        due = self.clock()
        while not stop.is_set():
            now = self.clock()
            if now < due:
                stop.wait(due - now)
                continue
            if wanted():
                yield self.frame_at(now - self.boot_time), now
            else:
                self.skipped += 1
            due += period
            if self.clock() - due > period:
                due = self.clock() + period
