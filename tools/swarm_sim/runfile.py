"""The run file: everything a drone process needs to know about a run, written once by the simulator.

Ports, keys, start times and the network layout live here, so a killed drone restarts with exactly
what it had (same state dir, same route clock), and nothing but this file, each drone's "up" mark
and the swarm's takeoff time crosses process boundaries.
"""
from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict

from tools.swarm_sim.scenario import Scenario

RUN_FILE = "run.json"
TAKEOFF_FILE = "takeoff"  # in the run directory: the swarm's takeoff time
UP_FILE = "up"  # in a drone's directory: its process is up


class Node(BaseModel):
    """One drone process: its index in the fleet, its key, its clock origin and its network endpoints."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    index: int
    key_file: str
    start_at: float  # when the simulator starts the process (the flights begin once every drone is up)
    mavlink_port: int
    zenoh_mode: str
    listen: list[str]
    connect: list[str]
    cell: int  # radio cell (router) in the "routers" network; 0 in a mesh
    role: str = "honest"  # honest | rogue (wrong key) | flood (garbage)


class RunFile(BaseModel):
    """The whole run, as the simulator planned it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    directory: Path
    scenario: Scenario
    swarm: str
    world: Path
    nodes: dict[str, Node]
    observer_connect: list[str]
    routers: list[str]  # listen endpoints of the radio cells' routers ("routers" network only)

    def agent_dir(self, name: str) -> Path:
        return self.directory / "agents" / name

    def mark_up(self, name: str) -> None:
        """The drone's process is up (idempotent): the swarm takes off once every drone is."""
        (self.agent_dir(name) / UP_FILE).touch()

    def is_up(self, name: str) -> bool:
        return (self.agent_dir(name) / UP_FILE).exists()

    def release_takeoff(self, at: float) -> float:
        """The swarm takes off at `at` (clock time), unless an earlier release holds; returns the time."""
        known = self.takeoff_time()
        if known is not None:
            return known
        (self.directory / TAKEOFF_FILE).write_text(repr(at))
        return at

    def takeoff_time(self) -> float | None:
        """When the swarm took off (every drone's hardware boot), or None before the release.

        Fifty processes starting on two cores take over a minute to import and open Zenoh; drones
        taking off as each came up flew the last one's boot with the first ones' cameras, and their
        flights ended over a minute apart. A drone restarted later resumes the flight under way.
        """
        try:
            return float((self.directory / TAKEOFF_FILE).read_text())
        except (FileNotFoundError, ValueError):
            return None

    def flights_end(self) -> float | None:
        """When the drones land, or None before the swarm took off."""
        takeoff = self.takeoff_time()
        return None if takeoff is None else takeoff + self.scenario.duration_s

    def save(self) -> Path:
        path = self.directory / RUN_FILE
        path.write_text(self.model_dump_json(indent=1))
        return path

    @classmethod
    def load(cls, directory: Path) -> RunFile:
        return cls.model_validate(json.loads((directory / RUN_FILE).read_text()))
