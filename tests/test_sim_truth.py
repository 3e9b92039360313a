"""Scoring a recovered map against the simulator's ground truth, and the PNG of the map over the world."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from protocol.models import FramePose, GlobalMap
from tools.swarm_sim.fleet import fleet_truth, plan_fleet
from tools.swarm_sim.frames import StartFrame
from tools.swarm_sim.layout import area_layout
from tools.swarm_sim.render import Camera, project_ground
from tools.swarm_sim.report import accuracy, format_figure
from tools.swarm_sim.report_png import MapLayers, drone_colours, write_map_png
from tools.swarm_sim.routes import assign_routes
from tools.swarm_sim.truth import (Frame2D, RunTruth, fitted_frame_errors, frame_errors, frame_to_world,
                                   landmark_rms, match_precision, overlapping_pairs, rigid_fit_2d,
                                   transform_errors, transform_precision)
from tools.swarm_sim.world import generate_world, world_info_for

TRUTH = RunTruth({
    "a": StartFrame(300.0, 200.0, math.radians(35.0)),
    "b": StartFrame(520.0, 260.0, math.radians(-120.0)),
    "c": StartFrame(310.0, 480.0, math.radians(170.0)),
})


def test_true_transform_maps_one_drones_local_coordinates_into_anothers() -> None:
    world_points = np.array([[350.0, 260.0], [410.0, 330.0], [280.0, 500.0]])
    for origin in "abc":
        for consensus in "abc":
            local_origin = TRUTH.starts[origin].to_local(world_points)
            local_consensus = TRUTH.starts[consensus].to_local(world_points)
            mapped = TRUTH.true_transform(origin, consensus).apply(local_origin)
            assert np.allclose(mapped, local_consensus, atol=1e-9)
    with pytest.raises(ValueError):
        TRUTH.true_transform("a", "zz")


def test_frame_errors_are_zero_for_the_truth_and_the_known_offset_when_perturbed() -> None:
    perfect = {o: TRUTH.true_transform(o, "a") for o in "abc"}
    for error in frame_errors(TRUTH, "a", perfect).values():
        assert error.yaw_deg == pytest.approx(0.0, abs=1e-9) and error.translation_m == pytest.approx(0.0, abs=1e-9)
    true_b = perfect["b"]
    perturbed = dict(perfect, b=Frame2D(true_b.yaw_rad + math.radians(2.0), true_b.tx + 3.0, true_b.ty - 4.0))
    errors = frame_errors(TRUTH, "a", perturbed)
    assert errors["b"].yaw_deg == pytest.approx(2.0) and errors["b"].translation_m == pytest.approx(5.0)
    assert errors["c"].yaw_deg == pytest.approx(0.0, abs=1e-9)


def test_fitted_frame_errors_place_every_frame_by_the_consensus_fit_not_by_its_origin() -> None:
    to_world = frame_to_world(TRUTH.starts["a"])  # the exact consensus -> world fit
    perfect = {o: TRUTH.true_transform(o, "a") for o in "abc"}
    for error in fitted_frame_errors(TRUTH, to_world, perfect).values():
        assert error.yaw_deg == pytest.approx(0.0, abs=1e-9) and error.translation_m == pytest.approx(0.0, abs=1e-9)
    # the fit 1 deg and (3, 4) m off moves every frame, the consensus origin's too, by as much at its origin
    nudge = Frame2D(math.radians(1.0), 3.0, 4.0)
    errors = fitted_frame_errors(TRUTH, nudge.compose(to_world), perfect)
    for origin in "abc":
        start = TRUTH.starts[origin]
        moved = nudge.apply(np.array([start.north_m, start.east_m]))
        assert errors[origin].yaw_deg == pytest.approx(1.0)
        assert errors[origin].translation_m == pytest.approx(float(np.hypot(*(moved - [start.north_m, start.east_m]))))
    assert errors["a"].translation_m > 5.0  # 1 deg about the world's origin adds to the shift at a's start


def test_a_map_that_places_no_origin_but_its_consensus_has_no_frame_error_not_a_zero_one() -> None:
    plans = plan_fleet(3, seed=21, duration_s=60.0)
    consensus_only = GlobalMap(agent="d000", consensus_origin="d000", map_hash="0" * 16,
                               frames={"d000": FramePose(x=0.0, y=0.0, z=0.0, yaw=0.0)}, landmarks=())
    alone = accuracy(plans, consensus_only, {})
    assert alone["aligned_origins"] == 1 and alone["max_yaw_error_deg"] is None
    assert alone["max_translation_error_m"] is None and format_figure(alone["max_yaw_error_deg"]) == "-"
    true_d001 = fleet_truth(plans).true_transform("d001", "d000")
    off = FramePose(x=true_d001.tx + 3.0, y=true_d001.ty - 4.0, z=0.0, yaw=true_d001.yaw_rad + math.radians(2.0))
    with_d001 = consensus_only.model_copy(update={"frames": {**consensus_only.frames, "d001": off}})
    placed = accuracy(plans, with_d001, {})
    assert placed["max_yaw_error_deg"] == pytest.approx(2.0)
    assert placed["max_translation_error_m"] == pytest.approx(5.0)


def test_landmark_rms_recovers_zero_for_perfect_and_the_radial_error_when_perturbed() -> None:
    angles = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    world = np.column_stack([400 + 80 * np.cos(angles), 300 + 80 * np.sin(angles)])
    to_consensus = frame_to_world(TRUTH.starts["b"]).inverse()
    perfect = landmark_rms(to_consensus.apply(world), world)
    assert perfect.rms_m == pytest.approx(0.0, abs=1e-9) and perfect.count == 24
    recovered = perfect.consensus_to_world
    expected = frame_to_world(TRUTH.starts["b"])
    assert (recovered.yaw_rad, recovered.tx, recovered.ty) == pytest.approx(
        (expected.yaw_rad, expected.tx, expected.ty))
    # A radial push of 1.5 m cannot be undone by any rotation or translation: the RMS left is exactly 1.5 m.
    pushed = np.column_stack([400 + 81.5 * np.cos(angles), 300 + 81.5 * np.sin(angles)])
    assert landmark_rms(to_consensus.apply(pushed), world).rms_m == pytest.approx(1.5)


def test_rigid_fit_recovers_a_known_motion_and_rejects_bad_input() -> None:
    rng = np.random.default_rng(1)
    source = rng.uniform(-100, 100, (30, 2))
    motion = Frame2D(math.radians(-63.0), 12.5, -40.0)
    fit = rigid_fit_2d(source, motion.apply(source))
    assert (fit.yaw_rad, fit.tx, fit.ty) == pytest.approx((motion.yaw_rad, motion.tx, motion.ty))
    with pytest.raises(ValueError):
        rigid_fit_2d(source, source[:-1])
    with pytest.raises(ValueError):
        rigid_fit_2d(source[:1], source[:1])
    bad = source.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError):
        landmark_rms(bad, source)


def test_match_precision_counts_matches_that_are_truly_the_same_ground() -> None:
    a = np.zeros((10, 2))
    b = np.zeros((10, 2))
    b[7:] = [[50.0, 0.0], [0.0, 12.0], [9.0, 9.0]]
    b[:7, 0] = np.linspace(0.0, 9.0, 7)
    score = match_precision(a, b, tolerance_m=10.0)
    assert (score.correct, score.total) == (7, 10) and score.precision == pytest.approx(0.7)
    assert match_precision(np.empty((0, 2)), np.empty((0, 2)), 10.0).precision is None


def test_transform_errors_are_measured_where_the_drones_share_ground() -> None:
    true = TRUTH.true_transform("b", "a")
    turned = Frame2D(true.yaw_rad + math.radians(1.0), true.tx, true.ty)  # a degree off, about b's origin
    far = np.array([300.0, 0.0])  # in b's frame, 300 m from its origin
    errors = transform_errors(TRUTH, {("b", "a"): turned, ("a", "b"): TRUTH.true_transform("a", "b")},
                              {("b", "a"): far, ("a", "b"): np.zeros(2)})
    assert errors[("b", "a")].yaw_deg == pytest.approx(1.0)
    assert errors[("b", "a")].translation_m == pytest.approx(300.0 * math.radians(1.0), rel=1e-4)  # 5.2 m there
    assert errors[("a", "b")].yaw_deg == pytest.approx(0.0, abs=1e-9)
    assert errors[("a", "b")].translation_m == pytest.approx(0.0, abs=1e-9)
    at_origin = transform_errors(TRUTH, {("b", "a"): turned}, {("b", "a"): np.zeros(2)})
    assert at_origin[("b", "a")].translation_m == pytest.approx(0.0, abs=1e-9)  # the turn is about b's origin


def test_transform_precision_needs_true_overlap_and_agreement_with_truth() -> None:
    wrong = TRUTH.true_transform("c", "a")
    accepted = {
        ("b", "a"): TRUTH.true_transform("b", "a"),
        ("c", "a"): Frame2D(wrong.yaw_rad + math.radians(20.0), wrong.tx, wrong.ty),
        ("c", "b"): TRUTH.true_transform("c", "b"),
    }
    errors = transform_errors(TRUTH, accepted, {pair: np.array([50.0, 50.0]) for pair in accepted})
    overlapping = [frozenset("ab"), frozenset("ac")]
    score = transform_precision(errors, overlapping)
    assert (score.correct, score.total, score.relevant) == (1, 3, 2)  # right but not overlapping: c-b
    assert score.precision == pytest.approx(1 / 3) and score.recall == pytest.approx(0.5)
    assert transform_precision({}, overlapping).precision is None


def test_overlapping_pairs_follow_shared_ground() -> None:
    line = np.linspace(0.0, 300.0, 50)
    tracks = {
        "a": np.column_stack([line, np.zeros(50)]),
        "b": np.column_stack([line, np.full(50, 80.0)]),
        "c": np.column_stack([line, np.full(50, 400.0)]),
        "d": np.full((3, 2), np.nan),
    }
    assert overlapping_pairs(tracks, footprint_radius_m=50.0) == {frozenset("ab")}
    assert overlapping_pairs(tracks, footprint_radius_m=30.0) == set()
    layout = area_layout(4)
    routes = assign_routes(layout, seed=2, duration_s=150.0)
    times = np.linspace(0.0, 150.0, 300)
    flown = {str(i): r.track(times)[:, :2] for i, r in enumerate(routes)}
    pairs = overlapping_pairs(flown, footprint_radius_m=0.25 * 2 * 80.0 * math.tan(math.radians(35.0)))
    sharing = set()  # areas with a stretch of common edge: their routes both fly it
    for a in layout.areas:
        for b in layout.areas[a.index + 1:]:
            along_north = min(a.north_max, b.north_max) - max(a.north_min, b.north_min)
            along_east = min(a.east_max, b.east_max) - max(a.east_min, b.east_min)
            if max(along_north, along_east) > 0 and abs(min(along_north, along_east)) < 1e-9:
                sharing.add(frozenset((str(a.index), str(b.index))))
    assert len(sharing) == 5 and pairs == sharing


def test_the_fleets_overlaps_connect_every_drone_for_any_fleet_size() -> None:
    """The simulator's default flight: whatever N, every drone is linked to drone 0 through shared ground."""
    times = np.arange(0.0, 120.0, 2.0)
    for n in [*range(2, 13), 16, 20, 25, 31, 42, 50, 64, 77, 100]:
        plans = plan_fleet(n, seed=1, duration_s=120.0)
        tracks = {plan.name: plan.route.track(times)[:, :2] for plan in plans}
        radius = min(plan.route.altitude_m for plan in plans) * math.tan(math.radians(35.0))
        links: dict[str, set[str]] = {name: set() for name in tracks}
        for pair in overlapping_pairs(tracks, footprint_radius_m=0.5 * radius):
            a, b = sorted(pair)
            links[a].add(b)
            links[b].add(a)
        seen, todo = {"d000"}, ["d000"]
        while todo:
            for other in links[todo.pop()] - seen:
                seen.add(other)
                todo.append(other)
        assert seen == set(tracks), f"{n} drones: {sorted(set(tracks) - seen)} share no ground with the rest"


def test_run_truth_round_trips_through_plain_dicts_and_rejects_bad_ones() -> None:
    assert RunTruth.from_dict(TRUTH.to_dict()) == RunTruth(dict(sorted(TRUTH.starts.items())))
    with pytest.raises(ValueError):
        RunTruth.from_dict({"a": {"north_m": 1.0, "east_m": 2.0}})
    with pytest.raises(ValueError):
        RunTruth.from_dict({"a": {"north_m": "x", "east_m": 2.0, "yaw_rad": 0.0}})
    with pytest.raises(ValueError):
        RunTruth.from_dict({"a": {"north_m": float("inf"), "east_m": 2.0, "yaw_rad": 0.0}})


def test_map_png_is_a_valid_non_blank_image_of_the_expected_size(tmp_path: Path) -> None:
    layout = area_layout(4, cell_m=100.0, margin_m=40.0)
    info = world_info_for(layout, seed=3, metres_per_pixel=0.5)
    world = generate_world(info)
    routes = assign_routes(layout, seed=3, duration_s=60.0)
    times = np.linspace(0.0, 60.0, 200)
    true_tracks = {f"d{i}": r.track(times)[:, :2] for i, r in enumerate(routes)}
    estimated = {name: track + np.array([3.0, -2.0]) for name, track in true_tracks.items()}
    starts = {name: StartFrame(*track[0], 0.3 * i) for i, (name, track) in enumerate(true_tracks.items())}
    layers = MapLayers(true_tracks, estimated, np.vstack([t[::40] for t in true_tracks.values()]), starts,
                       {n: (s.north_m + 2.0, s.east_m, s.yaw_rad + 0.05) for n, s in starts.items()})
    path = write_map_png(tmp_path / "map.png", world, info, layers, max_side_px=400)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = cv2.imread(str(path))
    scale = 400 / max(info.width_px, info.height_px)
    assert image.shape == (round(info.height_px * scale), round(info.width_px * scale), 3)
    assert max(image.shape) == 400
    assert image.reshape(-1, 3).std(axis=0).min() > 10
    for name, colour in drone_colours(list(true_tracks)).items():
        assert np.sum(np.all(image == np.array(colour, np.uint8), axis=2)) > 50, f"{name}'s track is missing"
    empty = cv2.imread(str(write_map_png(tmp_path / "empty.png", world, info, MapLayers(), max_side_px=400)))
    assert np.mean(np.any(image != empty, axis=2)) > 0.01, "layers must show over the background"
    with pytest.raises(OSError):
        write_map_png(tmp_path / "missing-dir" / "map.png", world, info, layers, max_side_px=400)


def test_fleet_plan_is_the_same_in_every_process_and_gives_landmark_truth() -> None:
    plans = plan_fleet(6, seed=21, duration_s=90.0)
    again = plan_fleet(6, seed=21, duration_s=90.0)
    assert [p.name for p in plans] == sorted(p.name for p in plans) == [f"d00{i}" for i in range(6)]
    for a, b in zip(plans, again):
        assert a.start == b.start and np.array_equal(a.model.drift.offsets, b.model.drift.offsets)
        assert np.array_equal(a.model.accel_bias, b.model.accel_bias)
    assert len({p.start.yaw_rad for p in plans}) == 6
    truth = fleet_truth(plans)
    assert set(truth.starts) == {p.name for p in plans}
    camera = Camera.from_hfov()
    plan = plans[2]
    pose = plan.route.pose_at(40.0)
    ground = plan.true_ground_point(40.0, camera, (100.0, 350.0))
    assert np.allclose(project_ground(camera, pose.position, pose.roll, pose.pitch, pose.yaw, ground),
                       [100.0, 350.0])
    assert np.linalg.norm(ground - pose.position[:2]) < pose.position[2] * -2
    with pytest.raises(ValueError):
        plan_fleet(3, seed=1, duration_s=10.0, layout=area_layout(4))
