"""What a simulator run does: the fleet, the flight, the network and the faults, from defaults or a TOML file.

Every field has a default, so `swarm-sim` needs no file; a scenario file (TOML) overrides any of them and
an invalid value fails at start naming the field.
"""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class KillRestart(_Strict):
    """SIGKILL one agent `at_s` seconds after the take-off and start it again `down_s` later, same state."""

    agent: Annotated[int, Field(ge=0)]
    at_s: Annotated[float, Field(ge=0)]
    down_s: Annotated[float, Field(ge=0)] = 10.0


class Partition(_Strict):
    """Cut the swarm in two halves that cannot hear each other from `at_s` until `heal_s` (s after the take-off)."""

    at_s: Annotated[float, Field(ge=0)]
    heal_s: Annotated[float, Field(gt=0)]

    @model_validator(mode="after")
    def _heals_after_cut(self) -> Partition:
        if self.heal_s <= self.at_s:
            raise ValueError("heal_s must come after at_s")
        return self


class Faults(_Strict):
    """Faults injected on demand; none by default."""

    kill: list[KillRestart] = Field(default_factory=list)
    partition: Partition | None = None
    rogue_agents: Annotated[int, Field(ge=0, le=8)] = 0  # agents with the wrong swarm key
    garbage_flooders: Annotated[int, Field(ge=0, le=8)] = 0  # peers putting random bytes on our keys
    flood_rate_hz: Annotated[float, Field(gt=0, le=1000)] = 20.0


class Scenario(_Strict):
    """One simulator run."""

    agents: Annotated[int, Field(ge=1, le=200)] = 50
    duration_s: Annotated[float, Field(ge=10, le=3600)] = 120.0  # flight time of each drone
    seed: int = 1
    fps: Annotated[float, Field(gt=0, le=30)] = 3.0
    width: Annotated[int, Field(ge=64, le=1920)] = 640
    height: Annotated[int, Field(ge=48, le=1080)] = 480
    hfov_deg: Annotated[float, Field(gt=10, lt=150)] = 70.0
    # 10 Hz: poses are interpolated along smooth routes (worst error 4.5 mm, yaw 0.007 deg at p99; 20 Hz gave
    # the same 5-agent accuracy) and half the ticks halve the autopilot's, the reader's and the loop's wake-ups.
    telemetry_hz: Annotated[float, Field(gt=0, le=100)] = 10.0
    stagger_s: Annotated[float, Field(ge=0, le=10)] = 0.3  # between process starts
    timeout_s: Annotated[float, Field(gt=0)] = 240.0  # after the last flight ends, give up converging
    network: Literal["mesh", "routers"] = "mesh"
    base_port: Annotated[int, Field(ge=1024, le=60000)] = 17600
    faults: Faults = Field(default_factory=Faults)

    @model_validator(mode="after")
    def _faults_fit(self) -> Scenario:
        for kill in self.faults.kill:
            if kill.agent >= self.agents:
                raise ValueError(f"faults.kill: agent {kill.agent} does not exist ({self.agents} agents)")
        if self.faults.partition is not None and self.network != "routers":
            raise ValueError("faults.partition needs network = \"routers\" (two radio cells to cut apart)")
        if self.faults.partition is not None and self.agents < 2:
            raise ValueError("faults.partition needs at least 2 agents")
        return self


class ScenarioError(ValueError):
    """A scenario file that cannot be used; one line per problem."""


def load_scenario(path: Path | None, **overrides: object) -> Scenario:
    """Defaults, then the TOML file, then command-line overrides (None values are ignored)."""
    data: dict[str, object] = {}
    if path is not None:
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as error:
            raise ScenarioError(f"{path}: {error}") from None
    data.update({key: value for key, value in overrides.items() if value is not None})
    try:
        return Scenario.model_validate(data)
    except ValidationError as error:
        lines = [f"{'.'.join(str(p) for p in e['loc']) or 'scenario'}: {e['msg']}" for e in error.errors()]
        raise ScenarioError("\n".join(lines)) from None
