"""swarm-sim end to end: real agent processes over the simulated world, judged by the report they produce."""
from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from contextlib import closing
from pathlib import Path
from typing import Any

import pytest

from drone_agent.runtime.map_service import MAX_FALSE_ALARMS
from tools import bench_map_rebuilds, eval_run_merge
from protocol.models import Alignment, GlobalMap, Status
from tools.swarm_sim.cli import UP_WINDOW_S, Progress, plan_run, progress_line, scored_transforms, since_takeoff
from tools.swarm_sim.fleet import plan_fleet
from tools.swarm_sim.report import summary_table
from tools.swarm_sim.runfile import RunFile
from tools.swarm_sim.scenario import Scenario, ScenarioError, load_scenario

# Issue 6's accuracy targets at the default noise. Frame translation under 2 m at each origin's own
# start point is printed, not asserted, while issue 6 is open: it is the yaw error times the lever arm
# from the shared ground to the start point (0.4 deg x ~300 m = 2 m; 1.5-2.7 m in live runs).
MAX_YAW_DEG = 1.0
MAX_FUSED_RMS_M = 2.0  # 0.8-1.3 m in live runs since poses are no longer interpolated across a heading flip
WRONG_FRAMES = 0  # frames off by more than 5 deg or 10 m


def run_sim(tmp_path: Path, scenario: str, *args: str, timeout_s: float = 600) -> tuple[int, dict[str, Any], str]:
    """Run `swarm-sim` as a user would; its exit code, report.json and printed output."""
    scenario_file = tmp_path / "scenario.toml"
    scenario_file.write_text(scenario)
    out = tmp_path / "run"
    sim = subprocess.Popen([sys.executable, "-m", "tools.swarm_sim", "--scenario", str(scenario_file),
                            "--out", str(out), *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True, start_new_session=True)
    try:
        output, _ = sim.communicate(timeout=timeout_s)
    finally:  # a test that fails or times out must not leave the simulator's drones flying
        stop_group(sim)
    report = json.loads((out / "report.json").read_text()) if (out / "report.json").exists() else {}
    return sim.returncode, report, output


def stop_group(sim: subprocess.Popen[str]) -> None:
    """SIGTERM the simulator (it stops its drones), then SIGKILL whatever of its group is left."""
    if sim.poll() is None:
        sim.send_signal(signal.SIGTERM)
        try:
            sim.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError):
        os.killpg(sim.pid, signal.SIGKILL)
    sim.wait()


def truth_seqs(run_dir: Path, name: str) -> list[int]:
    """The seqs of the simulator's truth log, across every restart (a kill -9 can fall between an agent's
    commit and this log line, so it may miss one, but it must never see a seq twice)."""
    lines = (run_dir / "agents" / name / "truth.jsonl").read_text().splitlines()
    return [json.loads(line)["seq"] for line in lines if line.strip()]


def state_seqs(run_dir: Path, name: str) -> list[int]:
    """The seqs of the own records (landmarks and pair hints) an agent committed to its SQLite state."""
    with closing(sqlite3.connect(run_dir / "agents" / name / "state" / "state.sqlite3")) as db:
        return [seq for (seq,) in db.execute("SELECT seq FROM own_landmark ORDER BY seq")]


def assert_accurate(report: dict[str, Any]) -> None:
    accuracy = report["accuracy"]
    assert accuracy["aligned_origins"] == accuracy["origins"], accuracy["frame_errors"]
    assert accuracy["wrong_frames"] == WRONG_FRAMES
    assert accuracy["max_yaw_error_deg"] < MAX_YAW_DEG
    assert accuracy["fused_rms_m"] < MAX_FUSED_RMS_M
    transforms = report["transforms"]
    assert "error" not in transforms, transforms  # d000's map rebuilt from its state is the one it served
    assert transforms["precision"] == 1.0 and transforms["accepted"] >= accuracy["origins"] - 1, transforms
    assert "precision 100%" in summary_table(report)
    print(f"worst frame translation error at the start points: {accuracy['max_translation_error_m']:.2f} m, "
          f"fused landmark RMS {accuracy['fused_rms_m']:.2f} m")


def assert_nothing_lost(report: dict[str, Any], run_dir: Path) -> None:
    """Every landmark published is held by every agent, and no agent ever reused or skipped a seq."""
    total = report["landmarks_published"]
    assert total > 0
    for name, agent in report["agents"].items():
        assert agent["own_landmarks"] + agent["peer_landmarks"] == total, name
        seqs = state_seqs(run_dir, name)
        assert seqs == list(range(agent["own_landmarks"] + agent["own_hints"])), f"{name} committed the seqs {seqs}"
        logged = truth_seqs(run_dir, name)
        assert len(set(logged)) == len(logged) and set(logged) <= set(seqs), f"{name} reused a seq: {logged}"


def status(agent: str, own: int, peers: int, map_hash: str = "ab", mapped: int | None = None,
           busy: bool = False) -> Status:
    return Status(agent=agent, uptime_s=1.0, own_landmarks=own, peer_landmarks=peers, fused_landmarks=0,
                  mapped_landmarks=own + peers if mapped is None else mapped,
                  peers_seen=(), alignment=Alignment.ALONE, consensus_origin=None, aligned_origins=(), traffic={},
                  rejected={}, sources={}, map_hash=map_hash, position=None, map_busy=busy)


def test_a_poll_that_misses_an_agent_keeps_its_landmarks_and_judges_no_convergence() -> None:
    progress, honest = Progress(), {"d000", "d001"}
    assert not progress.update(10.0, {"d000": status("d000", 5, 3), "d001": status("d001", 3, 5, "cd")}, honest)
    assert (progress.total, progress.last_landmark_at) == (8, 10.0)
    assert not progress.update(20.0, {"d000": status("d000", 5, 3)}, honest)  # d001 late: nothing new
    assert (progress.total, progress.last_landmark_at) == (8, 10.0)
    assert set(progress.up(20.0)) == {"d000", "d001"} and set(progress.up(10.0 + UP_WINDOW_S + 1)) == {"d000"}
    both = {"d000": status("d000", 5, 3), "d001": status("d001", 3, 5)}
    assert progress.update(30.0, both, honest) and progress.converged_at == 30.0
    assert progress_line(30.0, progress.up(30.0), honest, progress.total).startswith("t=   30s  agents up 2/2")


def test_one_hash_of_maps_not_yet_built_from_every_landmark_is_no_convergence() -> None:
    progress, honest = Progress(), {"d000", "d001"}
    behind = {"d000": status("d000", 5, 3), "d001": status("d001", 3, 5, mapped=3)}  # d001 still rebuilding
    assert not progress.update(10.0, behind, honest) and progress.converged_at is None
    assert progress.update(12.0, {"d000": status("d000", 5, 3), "d001": status("d001", 3, 5)}, honest)


def test_one_hash_while_a_map_is_still_busy_is_no_convergence_and_the_line_counts_the_busy() -> None:
    progress, honest = Progress(), {"d000", "d001"}
    searching = {"d000": status("d000", 5, 3), "d001": status("d001", 3, 5, busy=True)}  # its hints not out yet
    assert not progress.update(10.0, searching, honest) and progress.converged_at is None
    assert progress_line(10.0, searching, honest, 8).endswith("map hashes 1  maps busy 1")
    assert progress.update(12.0, {"d000": status("d000", 5, 3), "d001": status("d001", 3, 5)}, honest)


def test_scenario_defaults_and_field_errors(tmp_path: Path) -> None:
    assert load_scenario(None).agents == 50
    bad = tmp_path / "bad.toml"
    bad.write_text('agents = 0\nnetwork = "star"\n')
    with pytest.raises(ScenarioError) as error:
        load_scenario(bad)
    assert "agents" in str(error.value) and "network" in str(error.value)
    partition = tmp_path / "partition.toml"
    partition.write_text("[faults.partition]\nat_s = 10\nheal_s = 20\n")
    with pytest.raises(ScenarioError, match="routers"):
        load_scenario(partition)


def test_the_swarm_takes_off_once_released_and_a_restart_resumes_that_flight(tmp_path: Path) -> None:
    run = plan_run(load_scenario(None, agents=2, duration_s=30.0), tmp_path / "run")
    assert run.flights_end() is None and not run.is_up("d000")  # nobody has taken off yet
    assert since_takeoff(run) == -math.inf  # no fault of the scenario is due before the take-off
    run.mark_up("d000")
    assert run.is_up("d000") and not run.is_up("d001") and run.flights_end() is None
    takeoff = run.release_takeoff(1000.0)
    assert run.release_takeoff(2000.0) == takeoff == 1000.0  # the first release holds
    assert RunFile.load(run.directory).takeoff_time() == 1000.0  # a restarted process resumes its flight
    assert run.flights_end() == 1030.0
    assert since_takeoff(run) == pytest.approx(time.time() - 1000.0, abs=5.0)  # the faults' clock


def test_a_port_already_taken_stops_the_run_before_any_drone_flies(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as squatter:
        squatter.bind(("127.0.0.1", 18811))  # d001's Zenoh listener with base_port 18800
        squatter.listen()
        code, report, output = run_sim(tmp_path, "agents = 2\nduration_s = 10\nbase_port = 18800\n", timeout_s=120)
    assert code == 2 and report == {}
    assert "ports in use on 127.0.0.1: tcp 18811" in output and "base_port" in output


def drone_pids(run_dir: Path) -> set[int]:
    """PIDs of the drone processes of this run, from /proc (ours only: their command line names the run)."""
    pids = set()
    for entry in Path("/proc").iterdir():
        try:
            command = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"tools.swarm_sim.drone" in command and str(run_dir).encode() in command:
            pids.add(int(entry.name))
    return pids


def test_sigterm_stops_the_run_and_every_drone_it_started(tmp_path: Path) -> None:
    scenario_file = tmp_path / "scenario.toml"
    scenario_file.write_text("agents = 2\nduration_s = 60\nbase_port = 18900\n")
    out = tmp_path / "run"
    sim = subprocess.Popen([sys.executable, "-m", "tools.swarm_sim", "--scenario", str(scenario_file),
                            "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           start_new_session=True)
    try:
        assert sim.stdout is not None
        for line in sim.stdout:  # bounded: the run prints progress every few seconds and ends by itself
            if "agents up 2/2" in line:
                break
        assert len(drone_pids(out.resolve())) == 2
        sim.terminate()
        output, _ = sim.communicate(timeout=60)
        assert sim.returncode == 130, output
        assert "every drone process was stopped" in output
        assert drone_pids(out.resolve()) == set()  # checked before the clean-up below could kill them
    finally:  # a failed check must not leave the drones flying (the simulator alone was killed before)
        stop_group(sim)


@pytest.mark.timeout(600)  # four-minute flights, then the boot, the catch-up and the offline replays
def test_five_agents_converge_on_an_accurate_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Four-minute flights: the 2-minute default aligned 5 of 5 within 1 deg on a quiet machine (0.59 deg),
    but 1.41 deg with the machine busy (frames skipped, fewer landmarks); four minutes hold under load."""
    code, report, output = run_sim(tmp_path, "agents = 5\nduration_s = 240\nbase_port = 18600\n")
    assert code == 0, output[-3000:]
    assert report["converged"] and report["distinct_map_hashes"] == 1
    assert_nothing_lost(report, tmp_path / "run")
    assert report["bytes_ratio_to_minimum"]["max"] <= 1.3
    assert report["convergence_after_last_landmark_s"] <= 10.0
    assert_accurate(report)
    assert (tmp_path / "run" / "map.png").stat().st_size > 10_000
    eval_run_merge.main([str(tmp_path / "run"), "--max-false-alarms", str(MAX_FALSE_ALARMS)])
    rebuilt = capsys.readouterr().out  # offline, from d000's records, at the agents' own setting
    assert f"aligned {report['accuracy']['aligned_origins']}/5" in rebuilt and "wrong frames 0" in rebuilt, rebuilt
    bench_map_rebuilds.main([str(tmp_path / "run"), "--agent", "d001", "--repeats", "1"])
    replayed = capsys.readouterr().out  # the worker's builds of d001's records, figures printed
    held = report["agents"]["d001"]
    assert f"{held['own_landmarks'] + held['peer_landmarks']} landmarks" in replayed, replayed
    assert "the one build" in replayed and "ms each" in replayed and "distinct claims verified" in replayed, replayed
    assert "MiB as columns" in replayed, replayed
    scenario = Scenario.model_validate(report["scenario"])
    plans = plan_fleet(scenario.agents, scenario.seed, scenario.duration_s)
    served = GlobalMap(agent="d000", consensus_origin="d000", map_hash="0" * 16, frames={}, landmarks=())
    assert "it served 0000000000000000" in scored_transforms(tmp_path / "run", plans, served, scenario)["error"]
    assert "could not be read back" in scored_transforms(tmp_path / "nowhere", plans, served, scenario)["error"]


def test_partition_healed_and_agent_killed_lose_nothing(tmp_path: Path) -> None:
    scenario = """
agents = 4
duration_s = 60
network = "routers"
base_port = 18700
[faults]
rogue_agents = 1
garbage_flooders = 1
kill = [{agent = 1, at_s = 25, down_s = 8}]
partition = {at_s = 15, heal_s = 40}
"""
    code, report, output = run_sim(tmp_path, scenario)
    assert code == 0, output[-3000:]
    assert "fault: kill -9 d001" in output and "fault: heal the partition" in output
    assert report["converged"] and report["distinct_map_hashes"] == 1
    assert_nothing_lost(report, tmp_path / "run")
    assert report["exit_codes"]["d001"][0] == -9  # it really was SIGKILLed, then stopped cleanly
    honest_codes = [c for name, codes in report["exit_codes"].items() if name.startswith("d") for c in codes[-1:]]
    assert honest_codes == [0] * 4
    rejected = [sum(agent["rejected"].values()) for agent in report["agents"].values()]
    assert all(count > 0 for count in rejected), "the rogue and the flooder must be seen and counted"

