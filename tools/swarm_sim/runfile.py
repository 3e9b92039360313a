"""The run file: everything a drone process needs to know about a run, written once by the simulator.

Ports, keys, start times and the network layout live here, so a killed drone restarts with exactly
what it had (same state dir, same route clock), and nothing but this file (and each drone's takeoff
time, written beside its state) crosses process boundaries.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from pydantic import BaseModel, ConfigDict

from tools.swarm_sim.scenario import Scenario

RUN_FILE = "run.json"
TAKEOFF_FILE = "takeoff"


class Node(BaseModel):
    """One drone process: its index in the fleet, its key, its clock origin and its network endpoints."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    index: int
    key_file: str
    start_at: float  # when the simulator starts the process (the flight begins once it is up)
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

    def take_off(self, name: str) -> float:
        """The drone's takeoff time (its hardware's boot): now on its process's first start, the same
        time on a restart, which resumes the flight under way.

        Fifty processes starting on two cores take up to half a minute to import and open Zenoh; a
        flight clocked from the planned start flew that part with nobody filming.
        """
        known = self.takeoff_time(name)
        if known is not None:
            return known
        now = time.time()
        (self.agent_dir(name) / TAKEOFF_FILE).write_text(repr(now))
        return now

    def takeoff_time(self, name: str) -> float | None:
        """When the drone took off, or None before its process first came up."""
        try:
            return float((self.agent_dir(name) / TAKEOFF_FILE).read_text())
        except (FileNotFoundError, ValueError):
            return None

    def flights_end(self, names: set[str]) -> float | None:
        """When the last of these drones lands, or None while one of them has not taken off."""
        takeoffs = [self.takeoff_time(name) for name in names]
        if any(t is None for t in takeoffs):
            return None
        return max(t for t in takeoffs if t is not None) + self.scenario.duration_s

    def save(self) -> Path:
        path = self.directory / RUN_FILE
        path.write_text(self.model_dump_json(indent=1))
        return path

    @classmethod
    def load(cls, directory: Path) -> RunFile:
        return cls.model_validate(json.loads((directory / RUN_FILE).read_text()))
