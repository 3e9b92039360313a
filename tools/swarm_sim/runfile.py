"""The run file: everything a drone process needs to know about a run, written once by the simulator.

Ports, keys, boot times and the network layout live here, so a killed drone restarts with exactly
what it had (same state dir, same route clock), and nothing but this file crosses process boundaries.
"""
from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict

from tools.swarm_sim.scenario import Scenario

RUN_FILE = "run.json"


class Node(BaseModel):
    """One drone process: its index in the fleet, its key, its clock origin and its network endpoints."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    index: int
    key_file: str
    boot_time: float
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

    def save(self) -> Path:
        path = self.directory / RUN_FILE
        path.write_text(self.model_dump_json(indent=1))
        return path

    @classmethod
    def load(cls, directory: Path) -> RunFile:
        return cls.model_validate(json.loads((directory / RUN_FILE).read_text()))
