"""What an agent held at the end of a run, read back from a copy of its state, and its map rebuilt from it.

The global map is a pure function of the landmarks and pair hints held, so the map an agent served can be
built again offline, with every pair's statistics and transform (the snapshot on the wire carries only
the frames and the fused landmarks). Read-only: the run's own state is copied first, never opened.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from drone_agent.mapping import GlobalMap, GlobalMapBuilder, MapLandmark
from drone_agent.mapping.hints import PairHint
from drone_agent.runtime.config import MappingSection
from drone_agent.runtime.map_service import landmark_row, mapping_params, to_map_hint
from drone_agent.runtime.map_worker import to_map_landmark
from drone_agent.runtime.state import StateStore
from protocol import codec, models
from protocol.auth import load_swarm_key
from protocol.keys import landmark_key


@contextmanager
def copied_state(run_dir: Path, agent: str) -> Iterator[Path]:
    """A scratch copy of the agent's state directory, to open without touching the run's own."""
    with tempfile.TemporaryDirectory() as scratch:
        state = Path(scratch) / "state"
        shutil.copytree(run_dir / "agents" / agent / "state", state, ignore=shutil.ignore_patterns("state.lock"))
        yield state


def held_messages(run_dir: Path, agent: str) -> tuple[str, bytes, list[models.LandmarkDescriptor | models.PairHint]]:
    """The run's swarm id and key, and every record the agent held, decoded, from a copy of its state."""
    run = json.loads((run_dir / "run.json").read_text())
    key = load_swarm_key(run["nodes"][agent]["key_file"])
    swarm = run["swarm"]
    with copied_state(run_dir, agent) as state:
        store = StateStore(state, agent, swarm)
        try:
            records = [codec.decode(held.blob, key, swarm=swarm, keyexpr=landmark_key(swarm, held.origin, held.seq))
                       for held in store.all_landmarks()]
        finally:
            store.close()
    return swarm, key, [r for r in records if isinstance(r, (models.LandmarkDescriptor, models.PairHint))]


def held_records(run_dir: Path, agent: str) -> tuple[list[MapLandmark], list[PairHint], dict[tuple[str, int], float]]:
    """The agent's landmarks, hints and landmark sigmas, read from a copy of its state (never the run's own)."""
    landmarks, hints, sigmas = [], [], {}
    for record in held_messages(run_dir, agent)[2]:
        if isinstance(record, models.PairHint):
            hints.append(to_map_hint(record))
            continue
        landmark = to_map_landmark(landmark_row(record))
        if landmark is not None:
            landmarks.append(landmark)
            sigmas[landmark.key] = record.sigma
    return landmarks, hints, sigmas


def rebuilt_map(run_dir: Path, agent: str) -> GlobalMap:
    """The agent's global map built again from what it held, with the agent's default mapping settings
    (the simulator's drones run with them)."""
    landmarks, hints, _ = held_records(run_dir, agent)
    builder = GlobalMapBuilder(mapping_params(MappingSection()), searcher=agent)
    builder.add(landmarks)
    builder.add_hints(hints)
    return builder.build()
