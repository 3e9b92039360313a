"""The simulator merge evaluation: real recordings through the agent's pipeline, scored against truth."""
from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np

from drone_agent.runtime.config import PerceptionSection
from tools import eval_sim_merge
from tools.swarm_sim.fleet import plan_fleet
from tools.swarm_sim.render import Camera
from tools.swarm_sim.truth import frame_to_world

SCENARIO = eval_sim_merge.Scenario(drones=2, duration_s=30.0, seed=1, fps=5.0)


def test_a_small_fleet_is_recorded_observed_scored_and_cached(tmp_path: Path) -> None:
    score = eval_sim_merge.main(SCENARIO, tmp_path, workers=1)
    assert score.origins == 2 and score.wrong == 0
    assert score.per_origin[min(score.per_origin)] == (0.0, 0.0)
    assert score.fused_rms_m < 1.5  # the agent's own ground points against the simulator's truth
    (root,) = tmp_path.iterdir()
    assert root.name == f"{SCENARIO.key}-{eval_sim_merge.plan_key(plan_fleet(2, 1, 30.0))}"
    assert eval_sim_merge.plan_key(plan_fleet(2, 2, 30.0)) != eval_sim_merge.plan_key(plan_fleet(2, 1, 30.0))
    frame = next((root / "d000" / "frames").iterdir())
    stamp = frame.stat().st_mtime_ns
    again = eval_sim_merge.main(SCENARIO, tmp_path, workers=1)
    assert frame.stat().st_mtime_ns == stamp and again == score


def test_landmark_truth_agrees_with_the_true_start_frame(tmp_path: Path) -> None:
    """A landmark's own-frame position, carried to the world by the hidden start frame, is its true point."""
    plans, root = eval_sim_merge.ensure_recordings(SCENARIO, tmp_path, workers=1)
    observed = eval_sim_merge.load_observations(plans, root, PerceptionSection(), Camera.from_hfov(), workers=1)
    for plan, drone in zip(plans, observed):
        assert len(drone.positions) >= 10
        world = frame_to_world(plan.start).apply(drone.positions[:, :2])
        rms = math.sqrt(float(np.mean(np.sum((world - drone.true_world) ** 2, axis=1))))
        assert rms < 1.5, (plan.name, rms)


def test_an_unreadable_frame_is_counted_not_fatal(tmp_path: Path) -> None:
    plans, root = eval_sim_merge.ensure_recordings(SCENARIO, tmp_path, workers=1)
    copy = tmp_path / "copy"
    shutil.copytree(root / plans[0].name, copy)
    (copy / "frames" / "1700000000.050000.jpg").write_bytes(b"not a jpeg")
    drone = eval_sim_merge.observe_drone(plans[0], copy, PerceptionSection(), Camera.from_hfov())
    assert drone.skipped.get("unreadable") == 1 and len(drone.positions) >= 10
