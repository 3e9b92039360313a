"""swarm-map against two real agents on loopback replaying recorded flights: status, watch, render,
export, and the one-line errors for an unreachable swarm, no agents and a wrong key."""
from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from agent_harness import free_port, write_key
from swarm_map_live import AGENTS, BIN, SWARM, LiveSwarm, live_swarm, record_flights

from drone_agent.navigation.geodesy import north_east
from tools.swarm_map.cli import main
from tools.swarm_map.render import BACKGROUND

ORIGIN = (47.3977, 8.5456)


@pytest.fixture(scope="module")
def swarm(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSwarm]:
    flights = record_flights(tmp_path_factory.getbasetemp() / "swarm_map_flights")
    with live_swarm(tmp_path_factory.mktemp("swarm_map"), flights) as live:
        yield live


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def table_rows(text: str) -> dict[str, list[str]]:
    lines = text.strip().splitlines()
    header = lines[0].split()
    assert header[:5] == ["agent", "own", "peer", "fused", "mapped"]
    return {line.split()[0]: line.split() for line in lines[1:]}


def test_status_lists_every_alive_agent_through_the_console_script(swarm: LiveSwarm) -> None:
    done = subprocess.run([str(BIN / "swarm-map"), "status", *swarm.flags()], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    rows = table_rows(done.stdout)
    assert sorted(rows) == sorted(AGENTS)
    truth = swarm.statuses()
    for agent, cells in rows.items():
        assert int(cells[1]) >= 1 and int(cells[1]) <= truth[agent].own_landmarks  # counts only grow
        assert int(cells[4]) <= truth[agent].own_landmarks + truth[agent].peer_landmarks  # the map's landmarks
        assert cells[5] == "1"  # peers seen: the other agent
        assert len(cells[8]) == 16 and set(cells[8]) <= set("0123456789abcdef")  # the map hash
        assert cells[-3].startswith("camera:") and cells[-2].startswith("mavlink:")


def test_watch_refreshes_the_table_count_times(swarm: LiveSwarm, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "watch", "--count", "3", "--interval", "0.2", *swarm.flags())
    assert code == 0
    frames = [chunk for chunk in out.split(f"swarm {SWARM} at ")[1:]]
    assert len(frames) == 3
    for frame in frames:
        assert "2 alive" in frame.splitlines()[0]
        assert sorted(table_rows("\n".join(frame.splitlines()[1:]))) == sorted(AGENTS)


def test_render_writes_a_png_of_the_asked_size_with_thumbnails_and_tracks(
        swarm: LiveSwarm, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "map.png"
    for _ in range(3):  # the flight is live: retry until the map did not change between render and check
        code, out, err = run(capsys, "render", "-o", str(png), "--width", "800", "--height", "600",
                             "--agent", "d000", "--track-s", "2", "--track-interval", "0.4", *swarm.flags())
        assert code == 0, err
        snapshot = swarm.map_of("d000")
        assert snapshot is not None
        if f"map {snapshot.map_hash} of d000" in out:
            break
    assert f"map {snapshot.map_hash} of d000" in out
    image = cv2.imread(str(png), cv2.IMREAD_COLOR)
    assert image is not None and image.shape == (600, 800, 3)
    drawn = np.any(image != np.array(BACKGROUND, dtype=np.uint8), axis=2).mean()
    assert drawn > 0.01, f"only {drawn:.2%} of the picture is drawn"
    reported = out.split("wrote ")[1]
    landmarks = int(reported.split(" landmarks")[0].split(", ")[-1])
    thumbnails = int(reported.split("(")[1].split(" with thumbnails")[0])
    tracks = int(reported.split(" tracks")[0].split(", ")[-1])
    assert landmarks == len(snapshot.landmarks) >= 1
    assert thumbnails == landmarks  # both origins are alive and serve every landmark image
    assert tracks == len(set(snapshot.frames) & set(AGENTS)) >= 1  # each agent in d000's frame has a track


def test_export_geojson_holds_every_fused_landmark(swarm: LiveSwarm, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    out_file = tmp_path / "map.geojson"
    for _ in range(5):  # the flight is live: retry until the map did not change between export and check
        code, _, err = run(capsys, "export", "--format", "geojson", "-o", str(out_file), "--agent", "d001",
                           "--origin-lat", str(ORIGIN[0]), "--origin-lon", str(ORIGIN[1]), "--track-s", "0",
                           *swarm.flags())
        assert code == 0, err
        document = json.loads(out_file.read_text())
        snapshot = swarm.map_of("d001")
        assert snapshot is not None
        if document["properties"]["map_hash"] == snapshot.map_hash:
            break
    assert document["type"] == "FeatureCollection"
    assert document["properties"]["map_hash"] == snapshot.map_hash
    points = [f for f in document["features"] if f["properties"]["kind"] == "landmark"]
    assert len(points) == len(snapshot.landmarks) > 0
    for feature, landmark in zip(points, snapshot.landmarks):
        lon, lat = feature["geometry"]["coordinates"]
        north, east = north_east(lat, lon, ORIGIN)
        assert north == pytest.approx(landmark.position[0], abs=0.01)
        assert east == pytest.approx(landmark.position[1], abs=0.01)
        assert feature["properties"]["sources"] == [f"{r.origin}/{r.seq}" for r in landmark.sources]
    tracks = [f for f in document["features"] if f["properties"]["kind"] == "track"]
    origins = [t["properties"]["origin"] for t in tracks]
    assert "d001" in origins and set(origins) <= set(snapshot.frames)


def test_export_without_a_geographic_origin_is_local_json(swarm: LiveSwarm,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(capsys, "export", "--format", "geojson", "--agent", "d000", "--track-s", "0",
                         *swarm.flags())
    assert code == 0
    assert "local coordinates" in err
    document = json.loads(out)
    assert document["frame"] == {"consensus_origin": "d000", "axes": "NED metres"}
    assert len(document["landmarks"]) >= 1
    assert all(len(lm["position"]) == 3 and lm["sources"] for lm in document["landmarks"])


def test_a_wrong_key_is_one_line_and_a_non_zero_exit(swarm: LiveSwarm, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    wrong = tmp_path / "wrong.key"
    write_key(wrong)
    code, out, err = run(capsys, "status", "--connect", swarm.endpoint, "--swarm", SWARM, "--key-file", str(wrong))
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and "MAC" in err and "--key-file" in err


def test_no_agents_in_another_swarm(swarm: LiveSwarm, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(capsys, "status", "--connect", swarm.endpoint, "--swarm", "nobody",
                         "--key-file", str(swarm.key_file), "--timeout", "0.5")
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and "no agents alive in swarm 'nobody'" in err


def test_an_unreachable_swarm_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    key = tmp_path / "swarm.key"
    write_key(key)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    code, out, err = run(capsys, "render", "-o", str(tmp_path / "x.png"), "--connect", endpoint,
                         "--key-file", str(key))
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and "cannot reach the swarm" in err and endpoint in err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("argv, message", [
    (["status", "--connect", "tcp/127.0.0.1:1"], "no swarm key"),
    (["status", "--swarm", "Bad Id!", "--key-file", "{key}"], "invalid swarm id"),
    (["status", "--cfg", "novalue", "--key-file", "{key}"], "bad Zenoh override"),
    (["status", "--mode", "client", "--key-file", "{key}"], "give --connect or --multicast"),
    (["status", "--key-file", "{open_key}"], "group and others must have no access"),
])
def test_bad_settings_are_one_line_and_a_non_zero_exit(
        argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SWARM_KEY_FILE", raising=False)
    key, open_key = tmp_path / "swarm.key", tmp_path / "open.key"
    write_key(key)
    write_key(open_key, mode=0o644)
    code, out, err = run(capsys, *(a.format(key=key, open_key=open_key) for a in argv))
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and message in err, err
