"""Score the global map of a simulated fleet against the simulator's truth, offline, with the agent's own code.

Plans a fleet, writes its world, records every flight (frames folder + .tlog, cached under --cache per
scenario and fingerprint of the planned routes, so a changed layout or route is recorded afresh),
runs the agent's pipeline on each recording (PoseFeed over the .tlog's messages, LandmarkPipeline over
the frames in time order, as Agent._frames does), builds the global map and prints a table: origins
aligned, per-origin yaw / translation error, wrong transforms accepted, fused landmark RMS, build time.
Observations are cached per recording and perception settings, so tuning the mapping reruns in seconds.
Usage: python -m tools.eval_sim_merge --drones 6 --duration 180 [--seed 1] [--fps 10] [--cache DIR]
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ["MAVLINK20"] = "1"

import argparse  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from dataclasses import asdict, dataclass, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drone_agent.mapping import GlobalMap, GlobalMapBuilder, MapLandmark, MappingParams  # noqa: E402
from drone_agent.navigation.geolocation import CameraIntrinsics  # noqa: E402
from drone_agent.perception.frames import Grid  # noqa: E402
from drone_agent.runtime.agent import make_estimator  # noqa: E402
from drone_agent.runtime.config import MappingSection, PerceptionSection  # noqa: E402
from drone_agent.runtime.landmarks import LandmarkPipeline  # noqa: E402
from drone_agent.runtime.map_service import MAP_SCHEME, mapping_params  # noqa: E402
from drone_agent.runtime.mavlink_source import iter_messages  # noqa: E402
from drone_agent.runtime.pose_feed import PoseFeed  # noqa: E402
from tools.swarm_sim.fleet import DronePlan, fleet_truth, plan_fleet  # noqa: E402
from tools.swarm_sim.layout import area_layout  # noqa: E402
from tools.swarm_sim.recording import DEFAULT_EPOCH_S, record_flight  # noqa: E402
from tools.swarm_sim.render import Camera  # noqa: E402
from tools.swarm_sim.truth import RunTruth, frame_2d, frame_errors, landmark_rms, overlapping_pairs  # noqa: E402
from tools.swarm_sim.world import world_info_for, write_world  # noqa: E402

WRONG_YAW_DEG = 5.0
WRONG_TRANSLATION_M = 10.0
CACHE_VERSION = 3  # 2: a landmark lies at the novelty in its bin, not the bin centre; 3: found pixel by pixel


@dataclass(frozen=True)
class Scenario:
    """What identifies a set of recordings: the fleet, its flights and the camera rate."""

    drones: int
    duration_s: float
    seed: int
    fps: float

    @property
    def key(self) -> str:
        return f"n{self.drones}-s{self.seed}-d{self.duration_s:g}-f{self.fps:g}"


@dataclass(frozen=True)
class DroneObservations:
    """One drone's kept landmarks (own frame), their true world ground points and the pipeline's skips."""

    name: str
    positions: np.ndarray
    histograms: np.ndarray
    true_world: np.ndarray
    frames: int
    skipped: dict[str, int]


def sim_intrinsics(camera: Camera) -> CameraIntrinsics:
    """The simulated camera's pinhole, as the agent's [camera.intrinsics] would state it."""
    return CameraIntrinsics(camera.fx, camera.fy, camera.cx, camera.cy)


def plan_key(plans: list[DronePlan]) -> str:
    """A short fingerprint of the fleet's routes and start frames: a changed layout or route never reuses a cache."""
    digest = hashlib.blake2b(digest_size=6)
    for plan in plans:
        digest.update(plan.route.kind.encode())
        for array in (plan.route.start_ne, plan.route.event_times, plan.route.delta_v):
            digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
        digest.update(np.array([plan.route.altitude_m, plan.start.north_m, plan.start.east_m,
                                plan.start.yaw_rad]).tobytes())
    return digest.hexdigest()


def ensure_recordings(scenario: Scenario, cache: Path, workers: int) -> tuple[list[DronePlan], Path]:
    """The world and every drone's recording under cache/<scenario>-<plan key>; only what is missing is made."""
    plans = plan_fleet(scenario.drones, scenario.seed, scenario.duration_s)
    root = cache / f"{scenario.key}-{plan_key(plans)}"
    root.mkdir(parents=True, exist_ok=True)
    world = root / "world.npy"
    if not world.exists():
        write_world(world, world_info_for(area_layout(scenario.drones), scenario.seed))
    missing = [plan.index for plan in plans if not (root / plan.name / "done").exists()]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(_record_one, [(scenario, root, index) for index in missing]))
    return plans, root


def _record_one(job: tuple[Scenario, Path, int]) -> None:
    scenario, root, index = job
    plan = plan_fleet(scenario.drones, scenario.seed, scenario.duration_s)[index]
    out = root / plan.name
    record_flight(plan, root / "world.npy", out, scenario.duration_s, scenario.fps)
    (out / "done").write_text("ok\n")


def perception_key(section: PerceptionSection, intrinsics: CameraIntrinsics) -> str:
    """A short fingerprint of everything that changes a drone's observations."""
    text = json.dumps([CACHE_VERSION, section.model_dump(), asdict(intrinsics), MAP_SCHEME], sort_keys=True)
    return hashlib.blake2b(text.encode(), digest_size=6).hexdigest()


def observe_drone(plan: DronePlan, folder: Path, section: PerceptionSection, camera: Camera) -> DroneObservations:
    """The agent's per-frame pipeline over one recording, plus the true ground point of every landmark."""
    intrinsics = sim_intrinsics(camera)
    poses = PoseFeed(make_estimator("autopilot"), capacity=1 << 17)
    poses.feed(iter_messages(str(folder / "flight.tlog")))
    pipeline = LandmarkPipeline(
        grid=Grid(section.grid, section.grid, section.sub_grid, section.sub_grid), k_sigma=section.k_sigma,
        warmup=section.warmup_frames, duplicate_threshold=section.duplicate_threshold,
        duplicate_radius_m=section.duplicate_radius_m, camera=intrinsics,
        hfov_deg=90.0, scheme=MAP_SCHEME)
    observations = []
    paths = sorted((folder / "frames").glob("*.jpg"), key=lambda p: float(p.stem))
    for path in paths:
        image = cv2.imread(str(path))
        if image is None:
            pipeline.skipped["unreadable"] += 1
            continue
        observations += pipeline.process(image, float(path.stem), poses.at)
    observations += pipeline.finish(poses.at)
    # The truth of a landmark: the world ground truly seen at its pixel when it was captured.
    truth = [plan.true_ground_point(obs.captured_at - DEFAULT_EPOCH_S, camera, obs.pixel) for obs in observations]
    return DroneObservations(plan.name, np.array([o.position for o in observations]).reshape(-1, 3),
                             np.array([o.histogram for o in observations], dtype=np.uint8).reshape(-1, 512),
                             np.array(truth).reshape(-1, 2), len(paths), dict(pipeline.skipped))


def load_observations(plans: list[DronePlan], root: Path, section: PerceptionSection, camera: Camera,
                      workers: int) -> list[DroneObservations]:
    """Every drone's observations, from the cache when its recording and perception settings are unchanged."""
    key = perception_key(section, sim_intrinsics(camera))
    todo = [plan for plan in plans if not (root / plan.name / f"obs-{key}.npz").exists()]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for result in pool.map(_observe_one, [(plan, root / plan.name, section, camera) for plan in todo]):
            np.savez(root / result.name / f"obs-{key}.npz", positions=result.positions,
                     histograms=result.histograms, true_world=result.true_world,
                     meta=json.dumps({"frames": result.frames, "skipped": result.skipped}))
    loaded = []
    for plan in plans:
        with np.load(root / plan.name / f"obs-{key}.npz") as data:
            meta = json.loads(str(data["meta"]))
            loaded.append(DroneObservations(plan.name, data["positions"], data["histograms"], data["true_world"],
                                            meta["frames"], meta["skipped"]))
    return loaded


def _observe_one(job: tuple[DronePlan, Path, PerceptionSection, Camera]) -> DroneObservations:
    return observe_drone(*job)


def map_landmarks(observed: list[DroneObservations]) -> list[MapLandmark]:
    """Observations numbered per origin, as the agent's state store numbers them (0, 1, ...)."""
    return [MapLandmark(drone.name, seq, position, histogram)
            for drone in observed for seq, (position, histogram) in enumerate(zip(drone.positions, drone.histograms))]


@dataclass(frozen=True)
class Score:
    """The map's figures against truth."""

    origins: int
    aligned: int
    expected_components: int
    components: int
    accepted: int
    wrong: int
    worst_yaw_deg: float
    worst_translation_m: float
    fused_rms_m: float
    fused_count: int
    multi_source: int
    per_origin: dict[str, tuple[float, float]]


def score_map(built: GlobalMap, truth: RunTruth, observed: list[DroneObservations],
              overlaps: set[frozenset[str]]) -> Score:
    """Alignment per origin (in the largest component's frame), wrong accepted pairs, fused landmark RMS."""
    names = sorted(built.frames)
    roots: dict[str, list[str]] = {}
    for name in names:
        roots.setdefault(built.frames[name].root, []).append(name)
    main_root = min(roots, key=lambda r: (-len(roots[r]), r))
    members = roots[main_root]
    errors = frame_errors(truth, main_root, {o: frame_2d(built.frames[o].root_from_origin) for o in members})
    accepted = [s for s in built.pairs.values() if s.accepted and s.b_from_a is not None]
    wrong = 0
    for stats in accepted:
        assert stats.b_from_a is not None
        estimate, true = frame_2d(stats.b_from_a), truth.true_transform(stats.a, stats.b)
        yaw = abs(math.degrees(math.remainder(estimate.yaw_rad - true.yaw_rad, math.tau)))
        wrong += int(yaw > WRONG_YAW_DEG or math.hypot(estimate.tx - true.tx, estimate.ty - true.ty)
                     > WRONG_TRANSLATION_M)
    true_of = {(d.name, seq): d.true_world[seq] for d in observed for seq in range(len(d.true_world))}
    fused = [lm for lm in built.landmarks if lm.frame == main_root]
    estimated = np.array([lm.position[:2] for lm in fused]).reshape(-1, 2)
    true_points = np.array([np.mean([true_of[s] for s in lm.sources], axis=0) for lm in fused]).reshape(-1, 2)
    finite = np.all(np.isfinite(true_points), axis=1)
    rms = landmark_rms(estimated[finite], true_points[finite]).rms_m if finite.sum() >= 2 else math.nan
    return Score(len(names), len(members), _component_count(names, overlaps), len(roots), len(accepted), wrong,
                 max((e.yaw_deg for e in errors.values()), default=math.nan),
                 max((e.translation_m for e in errors.values()), default=math.nan), rms, len(fused),
                 sum(1 for lm in fused if len({o for o, _ in lm.sources}) > 1),
                 {o: (e.yaw_deg, e.translation_m) for o, e in errors.items()})


def _component_count(names: list[str], overlaps: set[frozenset[str]]) -> int:
    """Connected components of the true overlap graph: the best any merge can do."""
    parent = {name: name for name in names}

    def find(x: str) -> str:
        while parent[x] != x:
            x = parent[x]
        return x

    for pair in overlaps:
        a, b = sorted(pair)
        parent[find(a)] = find(b)
    return len({find(name) for name in names})


def true_overlaps(plans: list[DronePlan], duration_s: float, camera: Camera) -> set[frozenset[str]]:
    """Pairs whose true ground coverage overlaps (footprint radius from each route's altitude)."""
    times = np.arange(0.0, duration_s, 1.0)
    tracks = {plan.name: plan.route.track(times)[:, :2] for plan in plans}
    altitude = float(np.mean([-plan.route.pose_at(0.0).position[2] for plan in plans]))
    radius = altitude * camera.height / (2.0 * camera.fy)
    return overlapping_pairs(tracks, radius)


def timed_builds(landmarks: list[MapLandmark], params: MappingParams) -> tuple[GlobalMap, float, float]:
    """The one-shot build and its time (ms), and the incremental rebuild after the last landmark arrives."""
    started = time.perf_counter()
    builder = GlobalMapBuilder(params)
    builder.add(landmarks[:-1])
    builder.build()
    full_ms = (time.perf_counter() - started) * 1e3
    started = time.perf_counter()
    builder.add(landmarks[-1:])
    built = builder.build()
    return built, full_ms, (time.perf_counter() - started) * 1e3


def print_report(scenario: Scenario, observed: list[DroneObservations], score: Score, built: GlobalMap,
                 full_ms: float, incremental_ms: float) -> None:
    print(f"scenario {scenario.key}: {sum(len(d.positions) for d in observed)} landmarks from "
          f"{sum(d.frames for d in observed)} frames")
    print(f"{'origin':8} {'lms':>4} {'yaw_err':>8} {'trans_err':>9}  skipped")
    for drone in observed:
        yaw, shift = score.per_origin.get(drone.name, (math.nan, math.nan))
        skipped = ", ".join(f"{k}={v}" for k, v in sorted(drone.skipped.items()))
        print(f"{drone.name:8} {len(drone.positions):4d} {yaw:8.3f} {shift:9.2f}  {skipped}")
    reasons: dict[str, int] = {}
    for stats in built.pairs.values():
        reasons[stats.reason] = reasons.get(stats.reason, 0) + 1
    print(f"aligned {score.aligned}/{score.origins} in the largest component; components {score.components} "
          f"(true overlap graph: {score.expected_components})")
    print(f"pairs: {', '.join(f'{k}={v}' for k, v in sorted(reasons.items()))}; accepted {score.accepted}, "
          f"wrong {score.wrong} (> {WRONG_YAW_DEG:g} deg or > {WRONG_TRANSLATION_M:g} m)")
    print(f"worst yaw error {score.worst_yaw_deg:.3f} deg, worst translation error "
          f"{score.worst_translation_m:.2f} m, fused landmark RMS {score.fused_rms_m:.2f} m over "
          f"{score.fused_count} fused ({score.multi_source} seen by several origins)")
    print(f"build: one-shot {full_ms:.1f} ms, incremental after one landmark {incremental_ms:.1f} ms")


def main(scenario: Scenario, cache: Path, workers: int = 2, params: MappingParams | None = None,
         perception: PerceptionSection | None = None) -> Score:
    """Record (if needed), observe (if needed), build, score and print (defaults: the agent's config)."""
    camera = Camera.from_hfov()
    plans, root = ensure_recordings(scenario, cache, workers)
    observed = load_observations(plans, root, perception or PerceptionSection(), camera, workers)
    chosen = params or mapping_params(MappingSection())
    built, full_ms, incremental_ms = timed_builds(map_landmarks(observed), chosen)
    score = score_map(built, fleet_truth(plans), observed, true_overlaps(plans, scenario.duration_s, camera))
    print_report(scenario, observed, score, built, full_ms, incremental_ms)
    return score


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drones", type=int, default=6)
    parser.add_argument("--duration", type=float, default=180.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--fps", type=float, default=10.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=Path("build/eval_sim_cache"))
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="override a config default (perception.grid=5, mapping.match_threshold=0.7) "
                             "or a MappingParams field (params.top_k=3); values are JSON")
    args = parser.parse_args()
    overrides: dict[str, dict[str, object]] = {"perception": {}, "mapping": {}, "params": {}}
    for item in args.set:
        name, _, value = item.partition("=")
        section, _, field = name.partition(".")
        if section not in overrides or not field or not value:
            parser.error(f"--set wants SECTION.FIELD=VALUE with SECTION perception, mapping or params, got {item!r}")
        try:
            overrides[section][field] = json.loads(value)
        except json.JSONDecodeError:
            overrides[section][field] = value
    try:
        chosen = replace(mapping_params(MappingSection.model_validate(overrides["mapping"])), **overrides["params"])
        perception = PerceptionSection.model_validate(overrides["perception"])
    except (ValueError, TypeError) as error:
        parser.error(str(error))
    main(Scenario(args.drones, args.duration, args.seed, args.fps), args.cache, args.workers, chosen, perception)
