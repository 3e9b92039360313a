"""`swarm-sim`: N drones as N agent processes over a simulated world, judged against the ground truth.

The simulator plans the run (world, routes, keys, ports), starts the drone processes staggered,
releases their takeoff once all are up, injects the scenario's faults, and otherwise only watches:
it reads the agents' status and maps through Zenoh like an operator. It ends when every agent holds
every landmark, serves a map built from all of them, and reports the same map hash, or at the
timeout, then writes report.json and map.png into --out and prints a summary.
Exit status: 0 converged, 1 did not converge, 2 bad arguments.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import secrets
import signal
import socket
import sqlite3
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from drone_agent.runtime.state import STATE_FILE_NAME
from protocol import models
from protocol.errors import ProtocolError
from tools.swarm_sim.fleet import DronePlan, drone_name, plan_fleet
from tools.swarm_sim.held import rebuilt_map
from tools.swarm_sim.layout import area_layout
from tools.swarm_sim.network import TwoCells
from tools.swarm_sim.observer import Observer
from tools.swarm_sim.processes import DroneProcess, MemoryWatch
from tools.swarm_sim.records import read_own_records
from tools.swarm_sim.report import RunFacts, build_report, read_truth, summary_table, transform_accuracy, write_png
from tools.swarm_sim.runfile import Node, RunFile
from tools.swarm_sim.scenario import Scenario, ScenarioError, load_scenario
from tools.swarm_sim.truth import frame_2d
from tools.swarm_sim.world import world_info_for, write_world

SWARM = "sim"
POLL_S = 2.0
MEMORY_SAMPLE_S = 10.0  # between the memory watch's sweeps (peak RSS is a high-water mark; PSS is sampled)
UP_WINDOW_S = 15.0  # an agent heard this recently counts as up
# The swarm takes off together once every drone's process is up (at most this long after the start):
# fifty drones taking off as each came up stretched the flights over the minute their boots took.
MAX_BOOT_WAIT_S = 120.0
TAKEOFF_DELAY_S = 1.0
SEEDS = 3  # mesh agents connect to the first few agents' endpoints; gossip scouting does the rest


def write_key(path: Path) -> Path:
    """A fresh 32-byte swarm key, readable by its owner only."""
    path.write_bytes(secrets.token_bytes(32))
    path.chmod(0o600)
    return path


def plan_run(scenario: Scenario, out: Path) -> RunFile:
    """Lay out the run directory: world, keys, and every node's ports, clock origin and endpoints."""
    (out / "agents").mkdir(parents=True, exist_ok=True)
    started = time.time()
    world = write_world(out / "world.npy", world_info_for(area_layout(scenario.agents), scenario.seed))
    key, rogue_key = write_key(out / "swarm.key"), write_key(out / "rogue.key")
    base = scenario.base_port
    routers = [f"tcp/127.0.0.1:{base + 1}", f"tcp/127.0.0.1:{base + 2}"]
    seeds = [f"tcp/127.0.0.1:{base + 10 + i}" for i in range(min(SEEDS, scenario.agents))]
    names = [drone_name(i) for i in range(scenario.agents)]
    names += [f"rogue{i}" for i in range(scenario.faults.rogue_agents)]
    names += [f"flood{i}" for i in range(scenario.faults.garbage_flooders)]
    first_start = time.time() + 1.0
    nodes = {}
    for i, name in enumerate(names):
        cell = 0 if i < scenario.agents // 2 or scenario.network == "mesh" else 1
        index = i if i < scenario.agents else i % scenario.agents
        mesh = scenario.network == "mesh"
        nodes[name] = Node(
            index=index, key_file=str(rogue_key if name.startswith("rogue") else key),
            start_at=first_start + i * scenario.stagger_s, mavlink_port=base + 2000 + i,
            zenoh_mode="peer" if mesh else "client",
            listen=[f"tcp/127.0.0.1:{base + 10 + i}"] if mesh else [],
            connect=[s for s in seeds if s != f"tcp/127.0.0.1:{base + 10 + i}"] if mesh else [routers[cell]],
            cell=cell, role=name.rstrip("0123456789") if not name.startswith("d") else "honest")
        (out / "agents" / name).mkdir(exist_ok=True)
    run = RunFile(directory=out, scenario=scenario, swarm=SWARM, world=world, nodes=nodes,
                  observer_connect=seeds, routers=routers if scenario.network == "routers" else [])
    run.save()
    print(f"planned {len(names)} drones in {time.time() - started:.1f}s: world {world}", flush=True)
    return run


def busy_ports(run: RunFile, scenario: Scenario) -> list[str]:
    """The run's ports already taken on 127.0.0.1 (another run, or anything else listening)."""
    tcp = {scenario.base_port + k for k in (1, 2, 3)}
    for node in run.nodes.values():
        tcp.update(int(endpoint.rsplit(":", 1)[1]) for endpoint in node.listen)
    taken = [f"tcp {port}" for port in sorted(tcp) if not _free(port, socket.SOCK_STREAM)]
    return taken + [f"udp {node.mavlink_port}" for node in run.nodes.values()
                    if not _free(node.mavlink_port, socket.SOCK_DGRAM)]


def _free(port: int, kind: socket.SocketKind) -> bool:
    """True if `port` can be bound; a TCP port whose last run only left TIME_WAIT connections counts as
    free (SO_REUSEADDR, as Zenoh's listeners bind), one with a listener does not."""
    with socket.socket(socket.AF_INET, kind) as probe:
        if kind == socket.SOCK_STREAM:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def stop_drones(drones: list[DroneProcess], timeout_s: float = 20.0) -> None:
    """SIGTERM every drone at once, then wait for all (SIGKILL after `timeout_s`); a second Ctrl-C
    meanwhile must not orphan them. One by one, 50 busy drones took minutes to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for drone in drones:
        drone.ask_to_stop()
    deadline = time.monotonic() + timeout_s
    for drone in drones:
        drone.wait_stopped(deadline)


class Progress:
    """Tracks the swarm over polls: each agent's last status, when the last landmark appeared, when
    the swarm converged.

    A poll can miss a busy agent (its status queryable answers late): it keeps its last status, so
    the landmark total never dips and comes back as "new" landmarks (that moved the last landmark
    of a 50-drone run 45 s late), and it counts as up while heard within UP_WINDOW_S. Convergence is
    judged on one poll that heard every agent, each holding every landmark and serving a map built
    from all of them, none of them busy: one hash of maps still to be rebuilt is not one map (50 agents
    whose map workers had built nothing yet once "converged" on the empty map's hash, and one run agreed
    on a hash while 14 origins' searches had yet to publish their hints).
    """

    def __init__(self) -> None:
        self.total = 0
        self.last_landmark_at: float | None = None
        self.converged_at: float | None = None
        self.latest: dict[str, models.Status] = {}
        self._heard_at: dict[str, float] = {}

    def update(self, now: float, statuses: dict[str, models.Status], honest: set[str]) -> bool:
        mine = {n: s for n, s in statuses.items() if n in honest}
        self.latest.update(mine)
        self._heard_at.update(dict.fromkeys(mine, now))
        total = sum(s.own_landmarks for s in self.latest.values())
        if total != self.total:
            self.total, self.last_landmark_at, self.converged_at = total, now, None
        hashes = {s.map_hash for s in mine.values()}
        complete = all(s.own_landmarks + s.peer_landmarks == s.mapped_landmarks == total and not s.map_busy
                       for s in mine.values())
        converged = len(mine) == len(honest) and len(hashes) == 1 and "" not in hashes and complete and total > 0
        if converged and self.converged_at is None:
            self.converged_at = now
        if not converged:
            self.converged_at = None
        return converged

    def up(self, now: float) -> dict[str, models.Status]:
        """The last status of every agent heard within UP_WINDOW_S of `now`."""
        return {n: s for n, s in self.latest.items() if now - self._heard_at[n] <= UP_WINDOW_S}


def since_takeoff(run: RunFile) -> float:
    """Seconds the swarm has flown (negative before its take-off time, -inf before it is released)."""
    takeoff = run.takeoff_time()
    return -math.inf if takeoff is None else time.time() - takeoff


def progress_line(elapsed: float, statuses: dict[str, models.Status], honest: set[str], total: int) -> str:
    mine = [s for n, s in statuses.items() if n in honest]
    aligned = [len(s.aligned_origins) + 1 for s in mine if s.consensus_origin is not None]
    in_flight = sum(max(0, total - s.own_landmarks - s.peer_landmarks) for s in mine)
    return (f"t={elapsed:5.0f}s  agents up {len(mine)}/{len(honest)}  landmarks {total}  in flight {in_flight}  "
            f"aligned {min(aligned, default=0)}..{max(aligned, default=0)}  "
            f"map hashes {len({s.map_hash for s in mine})}  maps busy {sum(s.map_busy for s in mine)}")


def run_sim(scenario: Scenario, out: Path) -> int:
    """Plan, fly, watch, report. Returns the exit status."""
    run = plan_run(scenario, out)
    taken = busy_ports(run, scenario)
    if taken:
        print(f"swarm-sim: ports in use on 127.0.0.1: {', '.join(taken[:6])}{' ...' if len(taken) > 6 else ''}; "
              f"is another run going? Set base_port in a scenario file.", file=sys.stderr)
        return 2
    plans = plan_fleet(scenario.agents, scenario.seed, scenario.duration_s)
    drones = {name: DroneProcess(name, out, "tools.swarm_sim.flooder" if node.role == "flood" else
                                 "tools.swarm_sim.drone") for name, node in run.nodes.items()}
    honest = {n for n, node in run.nodes.items() if node.role == "honest"}
    flyers = {n for n, node in run.nodes.items() if node.role != "flood"}  # the flooder has no hardware
    key = Path(run.nodes[drone_name(0)].key_file).read_bytes()
    started = time.monotonic()
    kills = sorted(scenario.faults.kill, key=lambda k: k.at_s)
    restarts: list[tuple[float, str]] = []
    tracks: dict[str, list[tuple[float, float, float]]] = {n: [] for n in honest}
    progress = Progress()
    planned_end = max(node.start_at for node in run.nodes.values()) + MAX_BOOT_WAIT_S + scenario.duration_s
    statuses: dict[str, models.Status] = {}
    converged = False
    with ExitStack() as stack:
        groups = [[e] for e in run.routers] if run.routers else [run.observer_connect]
        cells = None
        if run.routers:
            cells = stack.enter_context(TwoCells((scenario.base_port + 1, scenario.base_port + 2),
                                                 scenario.base_port + 3))
        for name, drone in drones.items():
            delay = run.nodes[name].start_at - time.time()
            if delay > 0:
                time.sleep(delay)
            drone.start()
        stack.callback(stop_drones, list(drones.values()))
        stack.enter_context(MemoryWatch(drones.values(), MEMORY_SAMPLE_S))
        observer = stack.enter_context(Observer(groups, SWARM, key))
        partition = scenario.faults.partition
        while True:
            elapsed = time.monotonic() - started
            flown = since_takeoff(run)  # the scenario's fault times count from the swarm's take-off
            while kills and kills[0].at_s <= flown:
                kill = kills.pop(0)
                name = drone_name(kill.agent)
                print(f"t={elapsed:5.0f}s  fault: kill -9 {name} (restart in {kill.down_s:.0f}s)", flush=True)
                drones[name].kill()
                restarts.append((kill.at_s + kill.down_s, name))
            for due, name in [r for r in restarts if r[0] <= flown]:
                restarts.remove((due, name))
                print(f"t={elapsed:5.0f}s  fault: restart {name}", flush=True)
                drones[name].start()
            if run.takeoff_time() is None:
                up = sum(run.is_up(n) for n in flyers)
                if up == len(flyers) or elapsed >= MAX_BOOT_WAIT_S:
                    run.release_takeoff(time.time() + TAKEOFF_DELAY_S)
                    print(f"t={elapsed:5.0f}s  take-off: {up}/{len(flyers)} drones up", flush=True)
            if cells is not None and partition is not None:
                cut = partition.at_s <= flown < partition.heal_s
                if cut == cells.relay.connected:
                    print(f"t={elapsed:5.0f}s  fault: {'cut the swarm in two' if cut else 'heal the partition'}",
                          flush=True)
                    cells.relay.cut() if cut else cells.relay.heal()
            dead = {name: drones[name].died for name in honest if drones[name].died is not None}
            if dead:
                for name, code in sorted(dead.items()):
                    print(f"t={elapsed:5.0f}s  {name} exited by itself with code {code}: see "
                          f"{run.agent_dir(name) / 'agent.log'}", flush=True)
                break
            statuses = observer.statuses()
            for name, status in statuses.items():
                if name in tracks and status.position is not None:
                    tracks[name].append(status.position)
            converged = progress.update(elapsed, statuses, honest)
            print(progress_line(elapsed, progress.up(elapsed), honest, progress.total), flush=True)
            flights_end = run.flights_end()
            quiet = flights_end is not None and time.time() > flights_end and not kills and not restarts
            if quiet and converged:
                break
            if time.time() > (planned_end if flights_end is None else flights_end) + scenario.timeout_s:
                print("timeout: the swarm did not converge", flush=True)
                break
            time.sleep(POLL_S)
        maps = observer.maps()
        facts_cpu = {n: d.cpu_s() for n, d in drones.items() if n in honest}
        for drone in drones.values():
            drone.sample()
    wall = time.monotonic() - started
    snapshot = maps.get(min(honest)) if maps else None
    truths = {name: read_truth(run.agent_dir(name)) for name in honest}
    facts = RunFacts(wall_s=wall, converged=converged, last_landmark_s=progress.last_landmark_at,
                     converged_s=progress.converged_at, cpu_s=facts_cpu,
                     peak_rss_mb={n: d.peak_rss_mb for n, d in drones.items() if n in honest},
                     peak_agent_rss_mb={n: d.peak_agent_rss_mb for n, d in drones.items() if n in honest},
                     peak_worker_rss_mb={n: d.peak_worker_rss_mb for n, d in drones.items() if n in honest},
                     peak_pss_mb={n: d.peak_pss_mb for n, d in drones.items() if n in honest})
    records = {name: read_own_records(run.agent_dir(name) / "state" / STATE_FILE_NAME) for name in honest}
    transforms = scored_transforms(out, plans, snapshot, scenario)
    report = build_report(plans, progress.latest, snapshot, truths, facts, records, transforms)
    report["scenario"] = scenario.model_dump()
    report["exit_codes"] = {n: d.exit_codes for n, d in drones.items()}
    (out / "report.json").write_text(json.dumps(report, indent=1, default=str))
    png = write_png(out / "map.png", run.world, plans, scenario.duration_s, snapshot, report, tracks)
    print(summary_table(report))
    print(f"report: {out / 'report.json'}  map: {png}")
    return 0 if converged else 1


def scored_transforms(run_dir: Path, plans: list[DronePlan], snapshot: models.GlobalMap | None,
                      scenario: Scenario) -> dict[str, Any] | None:
    """The served map's pair transforms against the truth (report.transform_accuracy), read from its agent's
    map rebuilt offline from its state (the snapshot carries no pairs); why not, if that is not the map served.

    Two drones share ground where their tracks, swept by the swath of the lowest drone (the footprint's
    width, across the track), overlap."""
    if snapshot is None:
        return None
    try:
        rebuilt = rebuilt_map(run_dir, snapshot.agent)
    except (OSError, KeyError, ValueError, sqlite3.Error, ProtocolError) as error:
        return {"error": f"{snapshot.agent}'s state could not be read back ({type(error).__name__}: {error})"}
    if rebuilt.digest != snapshot.map_hash:
        return {"error": f"the map rebuilt from {snapshot.agent}'s state is {rebuilt.digest}, "
                         f"it served {snapshot.map_hash}"}
    accepted = {(s.a, s.b): frame_2d(s.b_from_a) for s in rebuilt.pairs.values() if s.accepted and s.b_from_a is not None}
    lowest = min(plan.route.altitude_m for plan in plans)
    radius = lowest * math.tan(math.radians(scenario.hfov_deg) / 2)
    return transform_accuracy(plans, accepted, scenario.duration_s, radius)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarm-sim", description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, help="number of drones (default 50)")
    parser.add_argument("--duration", type=float, dest="duration_s", help="flight time per drone, s (default 120)")
    parser.add_argument("--seed", type=int, help="world and routes seed (default 1)")
    parser.add_argument("--scenario", type=Path, help="a scenario TOML file (faults, network, camera, ...)")
    parser.add_argument("--out", type=Path,
                        help="run directory, new or empty (default: a new ./swarm-sim-out/run-<time>)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        scenario = load_scenario(args.scenario, agents=args.agents, duration_s=args.duration_s, seed=args.seed)
    except ScenarioError as error:
        print(f"swarm-sim: invalid scenario:\n{error}", file=sys.stderr)
        return 2
    out = args.out or Path("swarm-sim-out") / time.strftime("run-%Y%m%d-%H%M%S")
    if out.exists() and any(out.iterdir()):
        print(f"swarm-sim: {out} is not empty; choose another --out or remove it", file=sys.stderr)
        return 2
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    signal.signal(signal.SIGTERM, _interrupt)  # `timeout`, systemd or kill: stop the drones as on Ctrl-C
    try:
        return run_sim(scenario, out.resolve())
    except KeyboardInterrupt:
        print("swarm-sim: interrupted; every drone process was stopped", file=sys.stderr)
        return 130
