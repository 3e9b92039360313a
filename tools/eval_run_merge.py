"""Rebuild a finished swarm-sim run's global map with other mapping settings and score it against the truth.

Reads one agent's records (its state.sqlite3 holds every landmark and pair hint the swarm published),
rebuilds that agent's map offline with the agent's own code for each `--max-false-alarms` value, and
prints what the run's report prints: origins aligned, worst frame error, frames off by over 5 deg or
10 m, fused landmark RMS. Hints are the run's own (searched at the run's settings) and are verified
again at each value, as every agent verifies what it holds. The run directory is only read.
    .venv/bin/python -m tools.eval_run_merge swarm-sim-out/run-... --max-false-alarms 1,0.02
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from pathlib import Path  # noqa: E402

from drone_agent.mapping import GlobalMapBuilder, MapLandmark  # noqa: E402
from drone_agent.mapping.hints import PairHint  # noqa: E402
from drone_agent.runtime.config import MappingSection  # noqa: E402
from drone_agent.runtime.map_service import landmark_row, mapping_params, snapshot_message, to_map_hint  # noqa: E402
from drone_agent.runtime.map_worker import snapshot, to_map_landmark  # noqa: E402
from drone_agent.runtime.state import StateStore  # noqa: E402
from protocol import codec, models  # noqa: E402
from protocol.auth import load_swarm_key  # noqa: E402
from protocol.keys import landmark_key  # noqa: E402
from tools.swarm_sim.fleet import plan_fleet  # noqa: E402
from tools.swarm_sim.report import accuracy, read_truth  # noqa: E402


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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--agent", default="d000", help="whose records and map (default d000)")
    parser.add_argument("--max-false-alarms", default="1,0.02", help="comma-separated values to compare")
    args = parser.parse_args(argv)
    scenario = json.loads((args.run_dir / "run.json").read_text())["scenario"]
    plans = plan_fleet(scenario["agents"], scenario["seed"], scenario["duration_s"])
    truths = {plan.name: read_truth(args.run_dir / "agents" / plan.name) for plan in plans}
    landmarks, hints, sigmas = held_records(args.run_dir, args.agent)
    print(f"{args.run_dir.name}: {len(landmarks)} landmarks, {len(hints)} hints held by {args.agent}")
    for value in (float(v) for v in args.max_false_alarms.split(",")):
        params = dataclasses.replace(mapping_params(MappingSection()), max_false_alarms=value)
        builder = GlobalMapBuilder(params, searcher=args.agent)
        builder.add(landmarks)
        builder.add_hints(hints)
        score = accuracy(plans, snapshot_message(args.agent, snapshot(args.agent, builder.build(), sigmas, False)), truths)
        print(f"  max_false_alarms {value:g}: aligned {score['aligned_origins']}/{score['origins']}, "
              f"max yaw {score['max_yaw_error_deg']:.2f} deg, max translation {score['max_translation_error_m']:.1f} m, "
              f"wrong frames {score['wrong_frames']}, fused RMS {score['fused_rms_m']:.2f} m")


if __name__ == "__main__":
    main()
