"""The simulated ground, the nadir camera that renders it, and the routes drones fly over it."""
from __future__ import annotations

import math
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from tools.swarm_sim.camera import SimCamera
from drone_agent.navigation.dead_reckoning import GRAVITY_NED
from drone_agent.navigation.rotation import body_to_ned
from tools.swarm_sim.layout import AreaLayout, DroneArea, area_layout
from tools.swarm_sim.render import Camera, pixel_to_ground, project_ground, render
from tools.swarm_sim.routes import (assign_routes, attitude_for_acceleration, lawnmower_waypoints, perimeter_lap,
                                    random_waypoints, route_through)
from tools.swarm_sim.world import (OUTSIDE_COLOUR, STRIP_PX, World, WorldInfo, generate_world, open_world,
                                   sidecar_path, world_info_for, write_world)


@pytest.fixture(scope="module")
def world_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A world written once for the module, big enough for 30 tiles and any 4-drone layout's routes."""
    info = world_info_for(area_layout(4, cell_m=220.0), seed=11)
    return write_world(tmp_path_factory.mktemp("world") / "world.npy", info)


def _unit_histograms(tiles: list[np.ndarray]) -> np.ndarray:
    rows = []
    for tile in tiles:
        hist = cv2.calcHist([np.ascontiguousarray(tile)], [0, 1, 2], None, [8, 8, 8], [0, 256] * 3).ravel()
        hist -= hist.mean()
        rows.append(hist / np.linalg.norm(hist))
    return np.array(rows)


# --- world ---------------------------------------------------------------------------------------

def test_world_is_deterministic_for_a_seed_and_differs_across_seeds() -> None:
    layout = area_layout(1, cell_m=60.0, margin_m=20.0)
    first = generate_world(world_info_for(layout, seed=5))
    again = generate_world(world_info_for(layout, seed=5))
    other = generate_world(world_info_for(layout, seed=6))
    assert first.shape == (400, 400, 3) and first.dtype == np.uint8
    assert np.array_equal(first, again)
    assert np.mean(first != other) > 0.5


def test_world_has_several_dominant_colours_and_the_promised_objects(world_file: Path) -> None:
    image, _ = open_world(world_file)
    small = cv2.resize(image.image(), (680, 680), interpolation=cv2.INTER_AREA).reshape(-1, 3).astype(int)
    coarse = small // 64
    shares = np.bincount(coarse[:, 0] * 16 + coarse[:, 1] * 4 + coarse[:, 2], minlength=64) / len(coarse)
    assert (shares >= 0.01).sum() >= 5, "expected several distinct dominant colours"
    b, g, r = small[:, 0], small[:, 1], small[:, 2]
    greens = np.mean((g > r + 10) & (g > b + 10))
    yellows = np.mean((r > b + 25) & (g > b + 15))
    blue_roofs = np.mean(b > r + 60)
    assert greens > 0.1 and yellows > 0.05 and blue_roofs > 0.0005, (greens, yellows, blue_roofs)
    assert small.std(axis=0).min() > 10, "the ground must not be flat"


def test_colour_histograms_of_distinct_ground_are_often_alike(world_file: Path) -> None:
    image, info = open_world(world_file)
    tiles = [image.window(r, r + 360, c, c + 480) for r in range(0, info.height_px - 360, 360)
             for c in range(0, info.width_px - 480, 480)]
    corr = _unit_histograms(tiles) @ _unit_histograms(tiles).T
    pairs = corr[np.triu_indices(len(tiles), 1)]
    fooled = float(np.mean(pairs > 0.6))
    assert len(tiles) >= 30
    assert 0.2 < fooled < 0.98, f"share of distinct tiles passing the paper's 0.6: {fooled:.2f}"
    assert float(np.mean(pairs > 0.99)) < 0.05, "tiles must not be copies of each other"


def test_world_opens_as_a_read_only_memmap_with_its_sidecar(world_file: Path) -> None:
    image, info = open_world(world_file)
    assert isinstance(image.strips, np.memmap) and not image.strips.flags.writeable
    with pytest.raises(ValueError):
        image.strips[0, 0, 0, 0] = 1
    assert info == WorldInfo(0.25, image.shape[1], image.shape[0], 11)
    assert info.extent_east_m == pytest.approx(image.shape[1] * 0.25)


def test_the_world_file_holds_the_generated_image_and_windows_across_strips_read_it_back(tmp_path: Path) -> None:
    info = world_info_for(area_layout(1, cell_m=60.0, margin_m=20.0), seed=5)
    assert info.width_px % STRIP_PX != 0  # a last strip only partly used
    world, _ = open_world(write_world(tmp_path / "w.npy", info))
    image = generate_world(info)
    assert world.shape == image.shape and np.array_equal(world.image(), image)
    h, w = image.shape[:2]
    for r0, r1, c0, c1 in ((0, 1, 0, 1), (10, 200, 100, 300), (5, 9, STRIP_PX - 1, STRIP_PX + 1),
                           (0, h, w - 3, w), (50, 60, 2 * STRIP_PX, 3 * STRIP_PX), (0, h, 0, w)):
        window = world.window(r0, r1, c0, c1)
        assert window.flags.c_contiguous and np.array_equal(window, image[r0:r1, c0:c1]), (r0, r1, c0, c1)
    assert np.array_equal(World.from_image(image).image(), image)
    for outside in ((0, 10, w - 5, w + 1), (5, 5, 0, 10), (-1, 3, 0, 10)):
        with pytest.raises(ValueError, match="not inside"):
            world.window(*outside)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.json", "w.npy"]  # no temporary file left


def test_oversized_worlds_are_refused_and_failed_writes_leave_no_files(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="coarser pixels"):
        world_info_for(area_layout(4000), seed=1)
    assert world_info_for(area_layout(4000), seed=1, metres_per_pixel=0.5).width_px > 0
    with pytest.raises(ValueError):
        world_info_for(area_layout(1), seed=1, metres_per_pixel=0.0)
    with pytest.raises(TypeError):
        write_world(tmp_path / "w.npy", WorldInfo(0.25, 64, 64, "not a seed"))  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


def test_world_pixel_mapping_round_trips_and_puts_north_up() -> None:
    info = WorldInfo(0.5, 200, 100, 0)
    assert np.allclose(info.world_to_pixel(np.array([0.25, 0.25])), [0.0, 99.0])
    pts = np.array([[10.0, 3.0], [49.0, 99.0]])
    assert np.allclose(info.pixel_to_world(info.world_to_pixel(pts)), pts)
    north_more = info.world_to_pixel(np.array([[10.0, 5.0], [20.0, 5.0]]))
    assert north_more[1, 1] < north_more[0, 1]


def test_open_world_rejects_bad_files_with_a_clear_error(tmp_path: Path) -> None:
    missing = tmp_path / "none.npy"
    with pytest.raises(ValueError, match="sidecar"):
        open_world(missing)
    path = tmp_path / "w.npy"
    np.save(path, np.zeros((4, 9, 3), np.uint8))
    sidecar_path(path).write_text('{"metres_per_pixel": 0.25, "width_px": 8, "height_px": 4, "seed": 1}')
    with pytest.raises(ValueError, match="sidecar says"):
        open_world(path)
    path.write_bytes(b"not a numpy file")
    with pytest.raises(ValueError, match="cannot map"):
        open_world(path)
    sidecar_path(path).write_text("{broken")
    with pytest.raises(ValueError, match="sidecar"):
        open_world(path)


def _shared_edge_m(a: DroneArea, b: DroneArea) -> float:
    """Length of edge two areas share (0 when they are apart or meet at a corner point only)."""
    along_north = min(a.north_max, b.north_max) - max(a.north_min, b.north_min)
    along_east = min(a.east_max, b.east_max) - max(a.east_min, b.east_min)
    if abs(along_north) < 1e-9 and along_east > 0:
        return along_east
    if abs(along_east) < 1e-9 and along_north > 0:
        return along_north
    return 0.0


def _touching(layout: AreaLayout) -> dict[int, set[int]]:
    return {a.index: {b.index for b in layout.areas if b is not a and _shared_edge_m(a, b) > 0}
            for a in layout.areas}


def _connected(links: dict[int, set[int]]) -> bool:
    seen, todo = {0}, [0]
    while todo:
        for other in links[todo.pop()] - seen:
            seen.add(other)
            todo.append(other)
    return len(seen) == len(links)


def test_layout_gives_each_drone_its_own_area_with_shared_edges() -> None:
    layout = area_layout(10, cell_m=200.0, margin_m=100.0)
    assert [a.index for a in layout.areas] == list(range(10))
    for area in layout.areas:
        assert area.north_min >= 100.0 and area.east_min >= 100.0
        assert area.north_max <= layout.extent_north_m - 100.0 and area.east_max <= layout.extent_east_m - 100.0
        assert area.north_max - area.north_min == area.east_max - area.east_min == 200.0
    for a in layout.areas:
        for b in layout.areas[a.index + 1:]:
            apart_north = min(a.north_max, b.north_max) - max(a.north_min, b.north_min)
            apart_east = min(a.east_max, b.east_max) - max(a.east_min, b.east_min)
            assert min(apart_north, apart_east) <= 1e-9, f"areas {a.index} and {b.index} overlap"
            if apart_north >= -1e-9 and apart_east >= -1e-9:  # they touch: along an edge, never at a corner only
                assert _shared_edge_m(a, b) >= 100.0, (a, b)
    middle = np.array([layout.extent_north_m, layout.extent_east_m]) / 2
    distances = [np.linalg.norm(np.array(a.centre) - middle) for a in layout.areas]
    assert np.all(np.diff(distances) >= -1e-6), "drones are numbered from the middle out"
    with pytest.raises(ValueError):
        area_layout(0)


def test_layout_is_one_connected_patch_for_every_fleet_size() -> None:
    for n in range(2, 101):
        layout = area_layout(n)
        links = _touching(layout)
        assert _connected(links), f"{n} drones: the areas fall apart"
        assert len(links[0]) >= min(n - 1, 4), f"{n} drones: drone 0 has only {len(links[0])} neighbours"


# --- camera --------------------------------------------------------------------------------------

def _marker_world(mark_ne: tuple[float, float]) -> tuple[World, WorldInfo]:
    """A plain grey ground (400 m square at 0.25 m/px) with one red disc of 0.75 m radius at mark_ne."""
    info = WorldInfo(0.25, 1600, 1600, 0)
    world = np.full((1600, 1600, 3), 120, np.uint8)
    col, row = info.world_to_pixel(np.array(mark_ne))
    cv2.circle(world, (int(round(col * 16)), int(round(row * 16))), 3 * 16, (0, 0, 255), -1, cv2.LINE_AA,
               shift=4)
    return World.from_image(world), info


def _red_centroid(frame: np.ndarray) -> np.ndarray:
    redness = np.clip(frame[..., 2].astype(float) - frame[..., 1].astype(float), 0, None)
    assert redness.sum() > 0, "marker not visible"
    rows, cols = np.indices(redness.shape)
    return np.array([(cols * redness).sum(), (rows * redness).sum()]) / redness.sum()


@pytest.mark.parametrize(("yaw_deg", "offset_ne", "expected_du_dv"), [
    (0.0, (10.0, 0.0), (0.0, -1.0)),     # north of a north-facing drone: straight up in the image
    (0.0, (0.0, 10.0), (1.0, 0.0)),      # east of it: to the right
    (90.0, (0.0, 10.0), (0.0, -1.0)),    # east of an east-facing drone: up
    (90.0, (10.0, 0.0), (-1.0, 0.0)),    # north of it: to the left
])
def test_level_camera_puts_a_marker_where_the_pinhole_model_says(
        yaw_deg: float, offset_ne: tuple[float, float], expected_du_dv: tuple[float, float]) -> None:
    drone = np.array([200.0, 200.0, -80.0])
    world, info = _marker_world((200.0 + offset_ne[0], 200.0 + offset_ne[1]))
    camera = Camera.from_hfov(640, 480, 70.0)
    frame = render(world, info, camera, drone, 0.0, 0.0, math.radians(yaw_deg))
    shift = camera.fx * 10.0 / 80.0
    expected = np.array([camera.cx, camera.cy]) + shift * np.array(expected_du_dv)
    assert np.allclose(_red_centroid(frame), expected, atol=0.5)


@pytest.mark.parametrize(("roll_deg", "pitch_deg", "yaw_deg", "expected_offset_ne"), [
    (0.0, 10.0, 0.0, (1.0, 0.0)),     # nose up, facing north: the belly and the camera turn forward (north)
    (10.0, 0.0, 0.0, (0.0, -1.0)),    # right wing down: the belly and the camera turn left (west)
    (0.0, -10.0, 90.0, (0.0, -1.0)),  # nose down, facing east (accelerating): looks back (west)
])
def test_attitude_moves_the_image_centre_the_way_a_body_fixed_camera_does(
        roll_deg: float, pitch_deg: float, yaw_deg: float, expected_offset_ne: tuple[float, float]) -> None:
    camera = Camera.from_hfov(640, 480, 70.0)
    drone = np.array([200.0, 200.0, -80.0])
    centre = pixel_to_ground(camera, drone, math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg),
                             np.array([camera.cx, camera.cy]))
    expected = drone[:2] + 80.0 * math.tan(math.radians(10.0)) * np.array(expected_offset_ne)
    assert np.allclose(centre, expected, atol=1e-9)


def test_tilted_camera_renders_the_marker_at_its_projection() -> None:
    mark = (215.0, 190.0)
    world, info = _marker_world(mark)
    camera = Camera.from_hfov(640, 480, 70.0)
    pose = (np.array([205.0, 200.0, -95.0]), 0.08, -0.12, 2.3)
    expected = project_ground(camera, *pose, np.array(mark))
    assert 0 < expected[0] < 640 and 0 < expected[1] < 480
    assert np.allclose(_red_centroid(render(world, info, camera, *pose)), expected, atol=0.5)
    assert np.allclose(pixel_to_ground(camera, *pose, expected), mark, atol=1e-9)


def test_camera_beyond_the_world_sees_the_outside_colour_and_bad_poses_raise() -> None:
    world, info = _marker_world((200.0, 200.0))
    camera = Camera.from_hfov(64, 48, 70.0)
    far = render(world, info, camera, np.array([5000.0, 5000.0, -80.0]), 0.0, 0.0, 0.0)
    assert np.all(far == np.array(OUTSIDE_COLOUR, np.uint8))
    with pytest.raises(ValueError):
        render(world, info, camera, np.array([200.0, 200.0, 5.0]), 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        render(world, info, camera, np.array([np.nan, 200.0, -80.0]), 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        render(world, info, camera, np.array([200.0, 200.0, -80.0]), 1.4, 0.0, 0.0)
    with pytest.raises(ValueError):
        Camera.from_hfov(640, 480, 0.0)


def test_render_on_the_generated_world_sees_textured_ground(world_file: Path) -> None:
    image, info = open_world(world_file)
    frame = render(image, info, Camera.from_hfov(), np.array([340.0, 340.0, -90.0]), 0.02, -0.05, 1.0)
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    assert frame.reshape(-1, 3).std(axis=0).min() > 5


# --- routes --------------------------------------------------------------------------------------

def test_attitude_tilts_the_thrust_toward_the_acceleration() -> None:
    a = 9.80665 * math.tan(math.radians(10.0))
    roll, pitch = attitude_for_acceleration(np.array([a, 0.0, 0.0]), 0.0)
    assert math.degrees(pitch) == pytest.approx(-10.0) and roll == pytest.approx(0.0, abs=1e-12)
    roll, pitch = attitude_for_acceleration(np.array([0.0, a, 0.0]), 0.0)
    assert math.degrees(roll) == pytest.approx(10.0) and pitch == pytest.approx(0.0, abs=1e-12)
    roll, pitch = attitude_for_acceleration(np.array([0.0, a, 0.0]), math.pi / 2)
    assert math.degrees(pitch) == pytest.approx(-10.0) and roll == pytest.approx(0.0, abs=1e-12)


def test_route_attitude_and_derivatives_are_consistent_with_its_acceleration() -> None:
    routes = assign_routes(area_layout(3), seed=4, duration_s=120.0)
    h = 1e-3
    for route in routes:
        for t in np.linspace(0.0, route.end_time, 97):
            pose = route.pose_at(float(t))
            thrust_world = body_to_ned(pose.roll, pose.pitch, pose.yaw) @ pose.specific_force_body
            assert np.allclose(thrust_world, pose.acceleration - GRAVITY_NED, atol=1e-9)
            assert np.allclose(pose.specific_force_body[:2], 0.0, atol=1e-9)
            before, after = route.pose_at(float(t) - h), route.pose_at(float(t) + h)
            assert np.allclose((after.position - before.position) / (2 * h), pose.velocity, atol=1e-4)
            assert np.allclose((after.velocity - before.velocity) / (2 * h), pose.acceleration, atol=1e-4)
            assert math.hypot(pose.roll, pose.pitch) < math.radians(30)


def test_route_flies_its_waypoints_at_speed_and_stops_at_the_end() -> None:
    waypoints = np.array([[0.0, 0.0], [300.0, 0.0], [300.0, 300.0]])
    route = route_through("test", waypoints, speed=8.0, altitude_m=90.0, sigma_s=2.0)
    assert np.allclose(route.pose_at(0.0).velocity, 0.0, atol=0.1)
    middle = route.pose_at(route.event_times[0] + 300.0 / 8.0 / 2)
    assert np.allclose(middle.velocity, [8.0, 0.0, 0.0], atol=1e-6)
    assert middle.yaw == pytest.approx(0.0, abs=1e-9) and middle.position[2] == -90.0
    end = route.pose_at(route.end_time + 10.0)
    assert np.allclose(end.position[:2], [300.0, 300.0], atol=1e-3)
    assert end.yaw == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError):
        route_through("bad", np.array([[0.0, 0.0]]), 8.0, 90.0)
    with pytest.raises(ValueError):
        route.pose_at(float("nan"))


def test_assigned_routes_are_seeded_in_range_and_neighbours_see_common_ground() -> None:
    layout = area_layout(4)
    routes = assign_routes(layout, seed=9, duration_s=150.0)
    again = assign_routes(layout, seed=9, duration_s=150.0)
    assert [r.kind for r in routes] == ["lawnmower", "loop", "random", "lawnmower"]
    assert all(np.array_equal(a.delta_v, b.delta_v) for a, b in zip(routes, again))
    times = np.linspace(0.0, 150.0, 600)
    for route in routes:
        assert 80.0 <= route.altitude_m <= 100.0
        speeds = np.array([np.hypot(*route.pose_at(float(t)).velocity[:2]) for t in times[::20]])
        assert speeds.max() <= 12.0 + 1e-9
        assert route.end_time >= 150.0
    tracks = [r.track(times)[:, :2] for r in routes]
    half_footprint = min(r.altitude_m for r in routes) * math.tan(math.radians(35.0))
    links = _touching(layout)
    assert sum(len(v) for v in links.values()) >= 2 * 4
    for a, neighbours in links.items():
        for b in neighbours:
            gap = np.min(np.linalg.norm(tracks[a][:, None] - tracks[b][None, :], axis=2))
            assert gap < 0.5 * half_footprint, f"drones {a} and {b} never fly their shared edge"


def test_every_route_flies_its_whole_edge_first_and_stays_on_its_own_ground() -> None:
    layout = area_layout(6)
    for route, area in zip(assign_routes(layout, seed=5, duration_s=120.0), layout.areas):
        lap_s = 4 * (area.north_max - area.north_min) / float(np.linalg.norm(route.delta_v[0]))
        track = route.track(np.arange(0.0, 3 * route.sigma_s + lap_s + 5.0, 0.1))[:, :2]
        fractions = np.linspace(0.3, 0.7, 9)  # clear of the corners, which the smoothed route rounds off
        edge_points = np.vstack(
            [np.column_stack([np.full(9, north), area.east_min + fractions * (area.east_max - area.east_min)])
             for north in (area.north_min, area.north_max)]
            + [np.column_stack([area.north_min + fractions * (area.north_max - area.north_min), np.full(9, east)])
               for east in (area.east_min, area.east_max)])
        gaps = np.min(np.linalg.norm(edge_points[:, None] - track[None, :], axis=2), axis=1)
        # Where the lap ends the smoothed route turns a few metres short (~ speed x sigma / 2); an edge left out
        # would be missed by half the area (75 m).
        assert gaps.max() < 15.0, f"{route.kind} misses its edge by {gaps.max():.1f} m in its first lap"
        assert np.median(gaps) < 1.0, f"{route.kind} flies beside its edges rather than on them"
        whole = route.track(np.arange(0.0, 120.0, 1.0))[:, :2]
        outside = np.maximum.reduce([area.north_min - whole[:, 0], whole[:, 0] - area.north_max,
                                     area.east_min - whole[:, 1], whole[:, 1] - area.east_max, np.zeros(len(whole))])
        assert outside.max() < 5.0, f"{route.kind} strays {outside.max():.1f} m off its own area"


def test_no_route_turns_back_on_itself() -> None:
    """A half turn at rest flips the course-following heading in an instant, which no multirotor does."""
    times = np.arange(0.0, 300.0, 0.1)
    routes = assign_routes(area_layout(9), seed=2, duration_s=300.0)
    assert {r.kind for r in routes} == {"lawnmower", "loop", "random"}
    for route in routes:
        yaws = np.array([route.pose_at(float(t)).yaw for t in times])
        steps = np.degrees(np.abs(np.angle(np.exp(1j * np.diff(yaws)))))
        assert steps.max() < 10.0, f"{route.kind} turns {steps.max():.0f} deg in 0.1 s"


def test_perimeter_lap_starts_anywhere_and_goes_round_either_way() -> None:
    area = area_layout(1, cell_m=100.0, margin_m=0.0).areas[0]
    lap = perimeter_lap(area, 0.1, clockwise=True)
    assert np.allclose(lap[0], [40.0, 0.0]) and np.allclose(lap[-1], lap[0])
    assert np.allclose(lap[1:5], [[100.0, 0.0], [100.0, 100.0], [0.0, 100.0], [0.0, 0.0]])
    back = perimeter_lap(area, 0.1, clockwise=False)
    assert np.allclose(back[1:5], [[0.0, 0.0], [0.0, 100.0], [100.0, 100.0], [100.0, 0.0]])
    assert np.allclose(perimeter_lap(area, 1.6, clockwise=True)[0], [60.0, 100.0])


def test_random_waypoints_keep_to_the_edge_band_when_asked() -> None:
    area = area_layout(1, cell_m=150.0, margin_m=0.0).areas[0]
    points = random_waypoints(area, np.random.default_rng(3), 3000.0, edge_band_m=20.0)
    to_edge = np.minimum(np.minimum(points[:, 0], 150.0 - points[:, 0]), np.minimum(points[:, 1], 150.0 - points[:, 1]))
    assert len(points) > 20 and to_edge.min() >= 0.0 and to_edge.max() <= 20.0 + 1e-9
    legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert legs.min() >= 40.0
    anywhere = random_waypoints(area, np.random.default_rng(3), 3000.0)
    assert np.max(np.minimum(np.minimum(anywhere[:, 0], 150.0 - anywhere[:, 0]),
                             np.minimum(anywhere[:, 1], 150.0 - anywhere[:, 1]))) > 40.0


def test_random_waypoints_step_back_out_of_a_dead_end() -> None:
    # From the north-east corner, heading north-east, every point of the area is more than 120 deg off
    # course: the first draw cannot be a leg, so the walk must give up that start rather than hang.
    area = area_layout(1, cell_m=150.0, margin_m=0.0).areas[0]
    with pytest.raises(ValueError, match="no waypoint"):
        random_waypoints(area, np.random.default_rng(1), 500.0, start=np.array([150.0, 150.0]),
                         heading=math.radians(45.0))
    # Seed 27 walks into a dead end in the edge band (it hung before the step back): the walk goes on
    # and keeps every bound.
    points = random_waypoints(area, np.random.default_rng(27), 3000.0, start=np.array([0.0, 10.0]),
                              edge_band_m=30.0, heading=0.0)
    legs = np.diff(points, axis=0)
    courses = np.concatenate([[0.0], np.arctan2(legs[:, 1], legs[:, 0])])
    turns = np.abs(np.remainder(np.diff(courses) + math.pi, 2 * math.pi) - math.pi)
    assert np.linalg.norm(legs, axis=1).sum() >= 3000.0 and np.linalg.norm(legs, axis=1).min() >= 40.0
    assert turns.max() <= math.radians(120.0) + 1e-9
    # The swarm-sim plan that hung on it at planning: 25 drones, seed 1, a 180 s flight.
    assert len(assign_routes(area_layout(25), seed=1, duration_s=180.0)) == 25


def test_lawnmower_strips_reach_both_edges_of_the_area() -> None:
    area = area_layout(1, cell_m=200.0, margin_m=0.0).areas[0]
    points = lawnmower_waypoints(area, spacing_m=70.0, along_north=True)
    assert points[:, 1].min() == area.east_min and points[:, 1].max() == area.east_max
    assert len(points) == 2 * 4


# --- the drone process's camera --------------------------------------------------------------------

def test_sim_camera_paces_frames_on_its_clock_and_renders_the_route(world_file: Path) -> None:
    ticks = iter(np.arange(0.0, 100.0, 0.02) + 1000.0)
    route = assign_routes(area_layout(4), seed=11, duration_s=60.0)[0]
    cam = SimCamera(world_file, route, Camera.from_hfov(160, 120), clock=lambda: float(next(ticks)),
                    boot_time=990.0)
    assert isinstance(cam.world.strips, np.memmap) and not cam.world.strips.flags.writeable
    stop = threading.Event()
    shots = []
    for image, t in cam.frames(fps=10.0, stop=stop):
        shots.append((image, t))
        if len(shots) == 5:
            stop.set()
    lateness = np.array([t for _, t in shots]) - (1000.0 + 0.1 * np.arange(5))  # due: first clock read + k/fps
    assert np.all(lateness >= -1e-9) and np.all(lateness < 0.1), lateness
    for image, t in shots:
        assert image.shape == (120, 160, 3)
        assert np.array_equal(image, cam.frame_at(t - 990.0))
    assert not np.array_equal(shots[0][0], shots[-1][0]), "the drone moves between frames"
    with pytest.raises(ValueError):
        next(cam.frames(fps=0.0, stop=stop))


def test_sim_camera_renders_only_frames_the_agent_can_take(world_file: Path) -> None:
    ticks = iter(np.arange(0.0, 100.0, 0.02) + 1000.0)
    route = assign_routes(area_layout(4), seed=11, duration_s=60.0)[0]
    cam = SimCamera(world_file, route, Camera.from_hfov(160, 120), clock=lambda: float(next(ticks)),
                    boot_time=990.0)
    room = iter([True, False, False, True, False, True])
    stop = threading.Event()
    times = []
    for _, t in cam.frames(fps=10.0, stop=stop, wanted=lambda: next(room)):
        times.append(t)
        if len(times) == 3:
            stop.set()
    assert cam.skipped == 3
    lateness = np.array(times) - (1000.0 + np.array([0.0, 0.3, 0.5]))  # the skipped slots stay empty
    assert np.all(lateness >= -1e-9) and np.all(lateness < 0.1), times


def test_sim_camera_exposure_wanders_within_its_jitter(world_file: Path) -> None:
    route = assign_routes(area_layout(4), seed=11, duration_s=60.0)[0]
    steady = SimCamera(world_file, route, Camera.from_hfov(160, 120), exposure_jitter=0.0)
    wandering = SimCamera(world_file, route, Camera.from_hfov(160, 120), exposure_jitter=0.08, seed=3)
    gains = np.array([wandering.exposure_gain(t) for t in np.linspace(0.0, 200.0, 400)])
    assert gains.min() >= 0.92 - 1e-9 and gains.max() <= 1.08 + 1e-9 and gains.max() - gains.min() > 0.08
    t = float(np.linspace(0.0, 200.0, 400)[np.argmax(gains)])
    plain, bright = steady.frame_at(t).astype(float), wandering.frame_at(t).astype(float)
    unsaturated = bright < 250
    assert np.median(bright[unsaturated] / np.maximum(plain[unsaturated], 1)) == pytest.approx(gains.max(), abs=0.02)
    with pytest.raises(ValueError):
        SimCamera(world_file, route, exposure_jitter=0.7)
