"""swarm-map's pure parts on built inputs: frames into the consensus frame, the picture, the exports,
the status table and the track sampler (on a fake clock)."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from drone_agent.navigation.geodesy import north_east
from protocol.keys import KeyKind
from protocol.models import (
    Alignment,
    FramePose,
    FusedLandmark,
    GlobalMap,
    LandmarkRef,
    SourceHealth,
    Status,
    Traffic,
)
from tools.swarm_map.export import lat_lon, to_geojson, to_json
from tools.swarm_map.layers import build_layers, to_consensus
from tools.swarm_map.render import BACKGROUND, decode_thumbnail, nice_length, render_map
from tools.swarm_map.table import NO_REPLY, human_bytes, status_table
from tools.swarm_map.tracks import TrackSampler


def snapshot() -> GlobalMap:
    """d01's map: d02 turned a quarter east and shifted 100 m north; three fused landmarks."""
    return GlobalMap(
        agent="d01", consensus_origin="d01", map_hash="ab" * 8,
        frames={"d01": FramePose(x=0.0, y=0.0, z=0.0, yaw=0.0),
                "d02": FramePose(x=100.0, y=0.0, z=0.0, yaw=math.pi / 2)},
        landmarks=(
            FusedLandmark(position=(0.0, 0.0, 0.0), sigma=1.0, sources=(LandmarkRef(origin="d01", seq=0),)),
            FusedLandmark(position=(50.0, 80.0, 0.0), sigma=0.5,
                          sources=(LandmarkRef(origin="d02", seq=4), LandmarkRef(origin="d01", seq=2))),
            FusedLandmark(position=(-30.0, 20.0, 0.0), sigma=2.0, sources=(LandmarkRef(origin="d02", seq=1),)),
        ),
    )


def status(agent: str, position: tuple[float, float, float] | None = (1.0, 2.0, -50.0)) -> Status:
    return Status(
        agent=agent, uptime_s=61.0, own_landmarks=3, peer_landmarks=2, fused_landmarks=3, mapped_landmarks=5,
        peers_seen=("d02",),
        alignment=Alignment.ALIGNED, consensus_origin="d01", aligned_origins=("d02",),
        traffic={KeyKind.LANDMARK: Traffic(bytes_in=1500, bytes_out=2_500_000)}, rejected={},
        sources={"camera": SourceHealth(ok=True), "mavlink": SourceHealth(ok=False, detail="silent 3.0s")},
        map_hash="ab" * 8, position=position,
    )


def test_a_yawed_origin_moves_into_the_consensus_frame() -> None:
    pose = snapshot().frames["d02"]
    # d02's north is the consensus east: 10 m north of d02's origin is 10 m east of (100, 0).
    assert to_consensus(pose, np.array([[10.0, 0.0, -5.0]])) == pytest.approx(np.array([[100.0, 10.0, -5.0]]))
    rotated = FramePose(x=1.0, y=2.0, z=3.0, yaw=0.0, rotation=(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    assert to_consensus(rotated, np.array([[1.0, 0.0, 0.0]])) == pytest.approx(np.array([[1.0, 3.0, 3.0]]))


def test_tracks_outside_the_maps_component_are_kept_apart() -> None:
    layers = build_layers("s", snapshot(), {"d02": [(0.0, 0.0, -50.0), (10.0, 0.0, -50.0)], "d09": [(1.0, 1.0, 0.0)]})
    assert list(layers.tracks) == ["d02"] and layers.unplaced == ("d09",)
    assert layers.tracks["d02"][:, :2] == pytest.approx(np.array([[100.0, 0.0], [100.0, 10.0]]))
    assert layers.origins == ["d01", "d02"]


def test_the_picture_has_the_asked_size_thumbnails_tracks_and_a_scale_bar() -> None:
    layers = build_layers("s", snapshot(), {"d01": [(0.0, 0.0, -50.0), (40.0, 60.0, -50.0)]})
    red = np.zeros((30, 40, 3), np.uint8)
    red[:, :, 2] = 255
    image = render_map(layers, {("d01", 2): red}, width=640, height=480, thumbnail_px=40)
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    pure_red = np.all(image == (0, 0, 255), axis=2)
    assert pure_red.sum() > 0.8 * 40 * 30  # the thumbnail, pasted (its outline takes a little)
    assert np.any(image != np.array(BACKGROUND, np.uint8), axis=2).mean() > 0.005
    bar_row = image[480 - 25 + 3, :, :]
    assert np.all(bar_row[20:40] < 60)  # the scale bar starts at x=20 in ink


def test_a_picture_with_nothing_to_place_still_draws_and_too_small_is_refused() -> None:
    empty = build_layers("s", GlobalMap(agent="d01", consensus_origin="d01", map_hash="", frames={}, landmarks=()), {})
    assert render_map(empty, {}, 400, 300).shape == (300, 400, 3)
    with pytest.raises(ValueError, match="too small"):
        render_map(empty, {}, 100, 100)


def test_thumbnails_come_from_jpegs_and_garbage_is_skipped() -> None:
    ok, jpeg = cv2.imencode(".jpg", np.full((24, 32, 3), 128, np.uint8))
    assert ok
    frame = decode_thumbnail(jpeg.tobytes())
    assert frame is not None and frame.shape == (24, 32, 3)
    assert decode_thumbnail(b"\xff\xd8\xff" + b"not an image") is None


@pytest.mark.parametrize("target, expected", [(1.0, 1.0), (7.5, 5.0), (19.9, 10.0), (250.0, 200.0), (0.03, 0.02)])
def test_scale_bar_lengths_are_round(target: float, expected: float) -> None:
    assert nice_length(target) == pytest.approx(expected)


def test_geographic_coordinates_invert_the_agents_north_east() -> None:
    origin = (-33.86, 151.21)
    for north, east in ((0.0, 0.0), (1500.0, -800.0), (-20.0, 3000.0)):
        lat, lon = lat_lon(north, east, origin)
        assert north_east(lat, lon, origin) == pytest.approx((north, east), abs=1e-6)
    with pytest.raises(ValueError):
        lat_lon(0.0, 0.0, (91.0, 0.0))


def test_geojson_and_json_hold_every_landmark_and_track() -> None:
    layers = build_layers("s", snapshot(), {"d02": [(0.0, 0.0, -50.0), (10.0, 0.0, -50.0)], "d01": [(0.0, 0.0, -40.0)]})
    geo = to_geojson(layers, (47.0, 8.0))
    kinds = [f["properties"]["kind"] for f in geo["features"]]
    assert kinds == ["landmark"] * 3 + ["track"] * 2
    assert geo["features"][1]["properties"]["sources"] == ["d02/4", "d01/2"]
    assert [f["geometry"]["type"] for f in geo["features"][3:]] == ["Point", "LineString"]
    plain = to_json(layers)
    assert [lm["position"] for lm in plain["landmarks"]] == [[0.0, 0.0, 0.0], [50.0, 80.0, 0.0], [-30.0, 20.0, 0.0]]
    assert plain["tracks"]["d02"] == [[100.0, 0.0, -50.0], [100.0, 10.0, -50.0]]


def test_the_status_table_lists_agents_that_did_not_answer() -> None:
    busy = status("d02").model_copy(update={"map_busy": True})
    text = status_table(["d01", "d02", "d03"], {"d01": status("d01"), "d02": busy})
    header, first, second, third = text.splitlines()
    assert header.split()[:5] == ["agent", "own", "peer", "fused", "mapped"]
    assert first.split() == ["d01", "3", "2", "3", "5", "1", "d02", "d01", "ab" * 8, "done", "1.5k", "2.5M",
                             "camera:ok", "mavlink:silent", "61s"]
    assert second.split()[9] == "busy"
    assert third.split()[0] == "d03" and NO_REPLY in third
    assert [human_bytes(n) for n in (0, 999, 1000, 10**12)] == ["0", "999", "1.0k", "1000.0G"]


def test_the_sampler_keeps_moves_for_its_duration_on_a_fake_clock() -> None:
    now = [0.0]
    positions = iter([(0.0, 0.0, -50.0), (0.0, 0.0, -50.0), (5.0, 0.0, -50.0), None, (9.0, 1.0, -50.0)])

    def fetch() -> dict[str, Status]:
        return {"d01": status("d01", next(positions))}

    def sleep(seconds: float) -> None:
        now[0] += seconds

    sampler = TrackSampler(fetch, duration_s=4.0, interval_s=1.0, sleep=sleep, clock=lambda: now[0])
    assert sampler.run() == {"d01": [(0.0, 0.0, -50.0), (5.0, 0.0, -50.0), (9.0, 1.0, -50.0)]}
    assert now[0] == 4.0
    with pytest.raises(ValueError):
        TrackSampler(fetch, duration_s=1.0, interval_s=0.0)
