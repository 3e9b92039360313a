"""The renderer's fast path (a window of the world's strips, a replicated border inside it) changes no pixel."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from tools.swarm_sim.layout import area_layout
from tools.swarm_sim.render import WINDOW_PAD_PX, Camera, ground_to_image_homography, pixel_to_ground, render
from tools.swarm_sim.routes import assign_routes
from tools.swarm_sim.world import OUTSIDE_COLOUR, World, WorldInfo, open_world, world_info_for, write_world


@pytest.fixture(scope="module")
def world_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_world(tmp_path_factory.mktemp("world") / "world.npy", world_info_for(area_layout(2), seed=5))


def reference_render(world: World, info: WorldInfo, camera: Camera, position: np.ndarray, roll: float,
                     pitch: float, yaw: float) -> np.ndarray:
    """The plain way: cut the clipped window out of the whole image, warp it with a constant soil-coloured border."""
    corners = np.array([[0, 0], [camera.width - 1, 0], [camera.width - 1, camera.height - 1],
                        [0, camera.height - 1]], dtype=np.float64)
    footprint = info.world_to_pixel(pixel_to_ground(camera, position, roll, pitch, yaw, corners))
    c0 = max(0, math.floor(footprint[:, 0].min()) - WINDOW_PAD_PX)
    r0 = max(0, math.floor(footprint[:, 1].min()) - WINDOW_PAD_PX)
    c1 = min(info.width_px, math.ceil(footprint[:, 0].max()) + WINDOW_PAD_PX + 1)
    r1 = min(info.height_px, math.ceil(footprint[:, 1].max()) + WINDOW_PAD_PX + 1)
    if c1 <= c0 or r1 <= r0:
        return np.full((camera.height, camera.width, 3), OUTSIDE_COLOUR, np.uint8)
    window = np.ascontiguousarray(world.image()[r0:r1, c0:c1])
    to_ground = np.linalg.inv(info.ground_to_pixel_matrix()) @ np.array([[1.0, 0, c0], [0, 1.0, r0], [0, 0, 1.0]])
    homography = ground_to_image_homography(camera, position, roll, pitch, yaw) @ to_ground
    return cv2.warpPerspective(window, homography, (camera.width, camera.height), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=OUTSIDE_COLOUR)


def test_frames_along_a_route_are_the_reference_frames_pixel_for_pixel(world_file: Path) -> None:
    world, info = open_world(world_file)
    camera = Camera.from_hfov()
    route = assign_routes(area_layout(2), seed=5, duration_s=120.0)[0]
    for t in np.linspace(0.0, 120.0, 25):
        pose = route.pose_at(float(t))
        frame = render(world, info, camera, pose.position, pose.roll, pose.pitch, pose.yaw)
        assert np.array_equal(frame, reference_render(world, info, camera, pose.position, pose.roll, pose.pitch,
                                                      pose.yaw)), t


def test_frames_straddling_the_world_edge_show_the_soil_colour_beyond_it(world_file: Path) -> None:
    world, info = open_world(world_file)
    camera = Camera.from_hfov()
    assert info.extent_north_m > 250 and info.extent_east_m > 350
    for north, east, yaw in ((60.0, 300.0, 0.3), (200.0, 20.0, 2.0), (30.0, 30.0, -1.0)):
        position = np.array([north, east, -90.0])
        frame = render(world, info, camera, position, 0.03, -0.02, yaw)
        assert np.array_equal(frame, reference_render(world, info, camera, position, 0.03, -0.02, yaw))
        assert np.any(np.all(frame == np.array(OUTSIDE_COLOUR, np.uint8), axis=2)), (north, east)
