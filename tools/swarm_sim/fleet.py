"""The whole fleet's simulated hardware, rebuilt deterministically from (n_drones, seed, duration) in any process.

The simulator and every drone process call plan_fleet with the same arguments and get the same routes,
start frames and autopilot models, so nothing but those numbers needs to cross a process boundary.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tools.swarm_sim.autopilot import AutopilotNoise, TelemetryModel, start_frame_for
from tools.swarm_sim.frames import StartFrame
from tools.swarm_sim.layout import AreaLayout, area_layout
from tools.swarm_sim.render import Camera, pixel_to_ground
from tools.swarm_sim.routes import Route, assign_routes
from tools.swarm_sim.truth import RunTruth

DRIFT_HORIZON_MARGIN_S = 120.0


@dataclass(frozen=True, eq=False)
class DronePlan:
    """One drone's hidden truth: its route in the world, its start frame and its autopilot model."""

    index: int
    name: str
    route: Route
    start: StartFrame
    model: TelemetryModel

    def true_ground_point(self, t: float, camera: Camera, pixel: tuple[float, float]) -> np.ndarray:
        """World (north, east) of the ground seen at `pixel` at time t: the truth for a landmark's position."""
        pose = self.route.pose_at(t)
        return pixel_to_ground(camera, pose.position, pose.roll, pose.pitch, pose.yaw, np.array(pixel))


def drone_name(index: int) -> str:
    """Agent and origin id of drone `index` (sorts in index order up to 1000 drones)."""
    return f"d{index:03d}"


def plan_fleet(n_drones: int, seed: int, duration_s: float, noise: AutopilotNoise | None = None,
               layout: AreaLayout | None = None) -> list[DronePlan]:
    """Routes, start frames and telemetry models for every drone, the same in every process for the same inputs."""
    layout = layout or area_layout(n_drones)
    if len(layout.areas) != n_drones:
        raise ValueError(f"layout has {len(layout.areas)} areas for {n_drones} drones")
    noise = noise or AutopilotNoise()
    plans = []
    for index, route in enumerate(assign_routes(layout, seed, duration_s)):
        rng = np.random.default_rng([seed, index])
        start = start_frame_for(route, rng)
        model = TelemetryModel.create(route, start, noise, rng, duration_s + DRIFT_HORIZON_MARGIN_S)
        plans.append(DronePlan(index, drone_name(index), route, start, model))
    return plans


def fleet_truth(plans: list[DronePlan]) -> RunTruth:
    """The run's ground truth: every origin's start frame."""
    return RunTruth({plan.name: plan.start for plan in plans})
