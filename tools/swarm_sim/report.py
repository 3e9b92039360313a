"""The run's report: per-agent and overall figures, accuracy against the truth, a JSON file and a PNG."""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from protocol import models
from protocol.keys import KeyKind
from tools.swarm_sim.fleet import DronePlan, fleet_truth
from tools.swarm_sim.records import OwnRecords
from tools.swarm_sim.report_png import MapLayers, write_map_png
from tools.swarm_sim.truth import (Frame2D, FrameError, fitted_frame_errors, frame_errors, frame_to_world, landmark_rms,
                                   overlapping_pairs, transform_errors, transform_precision)
from tools.swarm_sim.world import open_world

GOSSIP_KINDS = (KeyKind.LANDMARK, KeyKind.BATCH, KeyKind.DIGEST, KeyKind.SYNC)
MATCH_TOLERANCE_M = 10.0
TRACK_SAMPLES = 400  # points along each true route (the map's tracks, the pairs' shared ground)


@dataclass(frozen=True)
class RunFacts:
    """What the simulator saw happen, beside the agents' own reports."""

    wall_s: float
    converged: bool
    last_landmark_s: float | None
    converged_s: float | None
    cpu_s: Mapping[str, float]
    peak_rss_mb: Mapping[str, float]
    peak_agent_rss_mb: Mapping[str, float]  # the agent process alone
    peak_worker_rss_mb: Mapping[str, float]  # its map worker alone
    peak_pss_mb: Mapping[str, float]


def read_truth(agent_dir: Path) -> dict[int, tuple[float, float]]:
    """seq -> true world (north, east) of an agent's own landmarks, from its truth log."""
    path = agent_dir / "truth.jsonl"
    found: dict[int, tuple[float, float]] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                found[int(row["seq"])] = (float(row["north"]), float(row["east"]))
    return found


def traffic_in(status: models.Status) -> tuple[int, int]:
    """Gossip bytes received (landmarks, digests, catch-up) and all bytes received."""
    gossip = sum(status.traffic[k].bytes_in for k in GOSSIP_KINDS if k in status.traffic)
    return gossip, sum(t.bytes_in for t in status.traffic.values())


def accuracy(plans: list[DronePlan], snapshot: models.GlobalMap, truths: Mapping[str, dict[int, tuple[float, float]]]
             ) -> dict[str, Any]:
    """Frame errors of every aligned origin, and the fused landmarks' RMS after the best rigid fit."""
    truth = fleet_truth(plans)
    consensus = snapshot.consensus_origin
    estimated = {o: Frame2D(f.yaw, f.x, f.y) for o, f in snapshot.frames.items()}
    errors = frame_errors(truth, consensus, estimated)
    fused, true_points, matches, correct = [], [], 0, 0
    for landmark in snapshot.landmarks:
        points = [truths.get(s.origin, {}).get(s.seq) for s in landmark.sources]
        known = [p for p in points if p is not None]
        if not known:
            continue
        fused.append(landmark.position[:2])
        true_points.append(np.mean(known, axis=0))
        origins = {s.origin for s in landmark.sources}
        if len(origins) > 1 and len(known) > 1:
            matches += 1
            spread = np.max(np.linalg.norm(np.array(known) - np.mean(known, axis=0), axis=1))
            correct += int(spread <= MATCH_TOLERANCE_M)
    fit = landmark_rms(np.array(fused), np.array(true_points)) if len(fused) >= 2 else None
    yaw = [e.yaw_deg for o, e in errors.items() if o != consensus]
    shift = [e.translation_m for o, e in errors.items() if o != consensus]
    fitted = fitted_frame_errors(truth, fit.consensus_to_world, estimated) if fit else {}
    return {
        "consensus_origin": consensus,
        "aligned_origins": len(snapshot.frames),
        "origins": len(plans),
        "frame_errors": _error_rows(errors),
        "max_yaw_error_deg": max(yaw, default=None),  # None: no origin but the consensus is placed
        "max_translation_error_m": max(shift, default=None),
        "wrong_frames": sum(1 for o, e in errors.items() if e.yaw_deg > 5 or e.translation_m > 10),
        "frame_errors_fitted": _error_rows(fitted),
        "max_yaw_error_fitted_deg": max((e.yaw_deg for e in fitted.values()), default=None),
        "max_translation_error_fitted_m": max((e.translation_m for e in fitted.values()), default=None),
        "fused_landmarks": len(snapshot.landmarks),
        "fused_rms_m": fit.rms_m if fit else None,
        "cross_drone_matches": matches,
        "cross_drone_match_precision": correct / matches if matches else None,
        "consensus_to_world": None if fit is None else [fit.consensus_to_world.yaw_rad,
                                                        fit.consensus_to_world.tx, fit.consensus_to_world.ty],
    }


def transform_accuracy(plans: list[DronePlan], accepted: Mapping[tuple[str, str], Frame2D], duration_s: float,
                       footprint_radius_m: float) -> dict[str, Any]:
    """The map's accepted pair transforms (a -> b) against the truth: the share that join drones whose true
    ground overlaps and agree with the truth within 5 deg and 10 m (precision), the share of the truly
    overlapping pairs they cover (recall), and their errors, the translation's where the two drones' tracks
    meet (halfway between their centres). A frame is placed through these transforms (spread by the joint
    fit where they close loops): their errors are where the frames' errors come from."""
    truth = fleet_truth(plans)
    times = np.linspace(0.0, duration_s, TRACK_SAMPLES)
    tracks = {p.name: p.route.track(times)[:, :2] for p in plans}
    centres = {name: track.mean(axis=0) for name, track in tracks.items()}
    shared = {(a, b): frame_to_world(truth.starts[a]).inverse().apply(0.5 * (centres[a] + centres[b]))
              for a, b in accepted}
    errors = transform_errors(truth, accepted, shared)
    score = transform_precision(errors, overlapping_pairs(tracks, footprint_radius_m))
    yaw = [e.yaw_deg for e in errors.values()]
    shift = [e.translation_m for e in errors.values()]
    return {
        "accepted": score.total, "correct": score.correct, "overlapping_pairs": score.relevant,
        "precision": score.precision, "recall": score.recall,
        "yaw_error_deg": {"median": float(np.median(yaw)) if yaw else None, "max": max(yaw, default=None)},
        "translation_error_m": {"median": float(np.median(shift)) if shift else None, "max": max(shift, default=None)},
        "errors": {f"{a}-{b}": {"yaw_deg": e.yaw_deg, "translation_m": e.translation_m}
                   for (a, b), e in errors.items()},
    }


def _error_rows(errors: Mapping[str, FrameError]) -> dict[str, dict[str, float]]:
    return {o: {"yaw_deg": e.yaw_deg, "translation_m": e.translation_m} for o, e in errors.items()}


def build_report(plans: list[DronePlan], statuses: Mapping[str, models.Status],
                 snapshot: models.GlobalMap | None, truths: Mapping[str, dict[int, tuple[float, float]]],
                 facts: RunFacts, records: Mapping[str, OwnRecords], transforms: Mapping[str, Any] | None = None
                 ) -> dict[str, Any]:
    """Every figure of the run, as one JSON-ready document; `transforms` scores the map's pair transforms
    (transform_accuracy, or why they could not be scored).

    The byte minimum of an agent is every other agent's descriptors once (their exact encoded sizes);
    pair hints ride the same stream and count as overhead above it.
    """
    published = {name: s.own_landmarks for name, s in statuses.items()}
    total = sum(published.values())
    all_descriptor_bytes = sum(r.descriptor_bytes for r in records.values())
    agents = {}
    for name, status in sorted(statuses.items()):
        gossip_in, all_in = traffic_in(status)
        own = records.get(name, OwnRecords())
        minimum = all_descriptor_bytes - own.descriptor_bytes
        agents[name] = {
            "own_landmarks": status.own_landmarks, "peer_landmarks": status.peer_landmarks,
            "own_hints": own.hints, "own_hint_bytes": own.hint_bytes,
            "fused_landmarks": status.fused_landmarks, "map_hash": status.map_hash,
            "bytes_in_gossip": gossip_in, "bytes_in_all": all_in,
            "bytes_out": sum(t.bytes_out for t in status.traffic.values()),
            "bytes_in_by_kind": {kind.value: t.bytes_in for kind, t in sorted(status.traffic.items())},
            "ratio_to_minimum": gossip_in / minimum if minimum else None,
            "rejected": dict(status.rejected), "cpu_s": facts.cpu_s.get(name), "peak_rss_mb": facts.peak_rss_mb.get(name),
            "peak_agent_rss_mb": facts.peak_agent_rss_mb.get(name),
            "peak_worker_rss_mb": facts.peak_worker_rss_mb.get(name), "peak_pss_mb": facts.peak_pss_mb.get(name),
        }
    ratios = [a["ratio_to_minimum"] for a in agents.values() if a["ratio_to_minimum"] is not None]
    return {
        "converged": facts.converged, "wall_s": facts.wall_s,
        "convergence_after_last_landmark_s": (None if facts.converged_s is None or facts.last_landmark_s is None
                                              else facts.converged_s - facts.last_landmark_s),
        "agents_reporting": len(statuses), "landmarks_published": total,
        "distinct_map_hashes": len({s.map_hash for s in statuses.values()}),
        "descriptor_bytes": all_descriptor_bytes / max(1, sum(r.descriptors for r in records.values())),
        "hints_published": sum(r.hints for r in records.values()),
        "hint_bytes_published": sum(r.hint_bytes for r in records.values()),
        "bytes_ratio_to_minimum": {"mean": float(np.mean(ratios)) if ratios else None, "max": max(ratios, default=None)},
        "peak_rss_mb_max": max(facts.peak_rss_mb.values(), default=None),
        "peak_agent_rss_mb_max": max(facts.peak_agent_rss_mb.values(), default=None),
        "peak_worker_rss_mb_max": max(facts.peak_worker_rss_mb.values(), default=None),
        "peak_pss_mb_max": max(facts.peak_pss_mb.values(), default=None),
        "cpu_s_total": sum(facts.cpu_s.values()),
        "accuracy": accuracy(plans, snapshot, truths) if snapshot is not None else None,
        "transforms": transforms,
        "agents": agents,
    }


def write_png(path: Path, world_path: Path, plans: list[DronePlan], duration_s: float,
              snapshot: models.GlobalMap | None, report: Mapping[str, Any],
              tracks: Mapping[str, list[tuple[float, float, float]]]) -> Path:
    """The global map over the world: true tracks, estimated tracks and origins, fused landmarks."""
    world, info = open_world(world_path)
    times = np.linspace(0.0, duration_s, TRACK_SAMPLES)
    layers_kwargs: dict[str, Any] = {
        "true_tracks": {p.name: p.route.track(times)[:, :2] for p in plans},
        "true_origins": {p.name: p.start for p in plans},
    }
    fit = (report.get("accuracy") or {}).get("consensus_to_world")
    if snapshot is not None and fit is not None:
        to_world = Frame2D(*fit)
        layers_kwargs["landmarks"] = to_world.apply(np.array([lm.position[:2] for lm in snapshot.landmarks]))
        estimated_tracks, estimated_origins = {}, {}
        for origin, frame in snapshot.frames.items():
            placed = to_world.compose(Frame2D(frame.yaw, frame.x, frame.y))
            estimated_origins[origin] = (placed.tx, placed.ty, placed.yaw_rad)
            own = np.array([p[:2] for p in tracks.get(origin, [])]).reshape(-1, 2)
            if len(own):
                estimated_tracks[origin] = placed.apply(own)
        layers_kwargs["estimated_tracks"] = estimated_tracks
        layers_kwargs["estimated_origins"] = estimated_origins
    return write_map_png(path, world.image(), info, MapLayers(**layers_kwargs))


def summary_table(report: Mapping[str, Any]) -> str:
    """The few lines a person reads at the end of a run."""
    acc = report.get("accuracy") or {}
    ratio = report["bytes_ratio_to_minimum"]

    rows = [
        ("converged", str(report["converged"])),
        ("wall time", f"{report['wall_s']:.0f} s"),
        ("agents reporting", str(report["agents_reporting"])),
        ("landmarks published", str(report["landmarks_published"])),
        ("pair hints published", f"{report['hints_published']} ({report['hint_bytes_published'] / 1024:.0f} KiB)"),
        ("distinct map hashes", str(report["distinct_map_hashes"])),
        ("aligned origins", f"{acc.get('aligned_origins', 0)}/{acc.get('origins', '-')}"),
        ("max yaw error", f"{format_figure(acc.get('max_yaw_error_deg'), '.2f')} deg"),
        ("max frame translation error", f"{format_figure(acc.get('max_translation_error_m'), '.2f')} m"),
        ("worst frame after the landmark fit", f"{format_figure(acc.get('max_yaw_error_fitted_deg'))} deg, "
                                               f"{format_figure(acc.get('max_translation_error_fitted_m'))} m"),
        ("fused landmark RMS", f"{format_figure(acc.get('fused_rms_m'))} m"),
        ("cross-drone match precision", format_figure(acc.get("cross_drone_match_precision"), ".2%")),
        ("accepted transforms", _transforms_line(report.get("transforms"))),
        ("convergence after last landmark",
         f"{format_figure(report['convergence_after_last_landmark_s'], '.1f')} s"),
        ("bytes in / minimum (mean, max)", f"{format_figure(ratio['mean'])}, {format_figure(ratio['max'])}"),
        ("peak RSS / PSS per agent (max)",
         f"{format_figure(report['peak_rss_mb_max'], '.0f')} / "
         f"{format_figure(report['peak_pss_mb_max'], '.0f')} MB"),
        ("peak RSS, agent / map worker (max)",
         f"{format_figure(report['peak_agent_rss_mb_max'], '.0f')} / "
         f"{format_figure(report['peak_worker_rss_mb_max'], '.0f')} MB"),
        ("CPU, all agents", f"{report['cpu_s_total']:.0f} s"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k.ljust(width)}  {v}" for k, v in rows)


def _transforms_line(transforms: Mapping[str, Any] | None) -> str:
    """The pair transforms' row of the summary: their count, precision, recall and errors."""
    if not transforms:
        return "-"
    if "error" in transforms:
        return f"not scored: {transforms['error']}"
    yaw, shift = transforms["yaw_error_deg"], transforms["translation_error_m"]
    return (f"{transforms['accepted']}, precision {format_figure(transforms['precision'], '.0%')}, recall "
            f"{format_figure(transforms['recall'], '.0%')}; errors median {format_figure(yaw['median'])} deg "
            f"{format_figure(shift['median'])} m, "
            f"max {format_figure(yaw['max'])} deg {format_figure(shift['max'])} m")


def format_figure(value: Any, spec: str = ".2f") -> str:
    """A figure of the summary; "-" when there is none."""
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)
