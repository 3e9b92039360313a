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
from pathlib import Path  # noqa: E402

from drone_agent.mapping import GlobalMapBuilder  # noqa: E402
from drone_agent.runtime.config import MappingSection  # noqa: E402
from drone_agent.runtime.map_service import mapping_params, snapshot_message  # noqa: E402
from drone_agent.runtime.map_worker import snapshot  # noqa: E402
from tools.swarm_sim.fleet import plan_fleet  # noqa: E402
from tools.swarm_sim.held import held_records  # noqa: E402
from tools.swarm_sim.report import accuracy, format_figure, read_truth  # noqa: E402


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
              f"max yaw {format_figure(score['max_yaw_error_deg'])} deg, "
              f"max translation {format_figure(score['max_translation_error_m'], '.1f')} m, "
              f"wrong frames {score['wrong_frames']}, fused RMS {format_figure(score['fused_rms_m'])} m")


if __name__ == "__main__":
    main()
