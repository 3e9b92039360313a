"""Whole agents against hostile peers and failing hardware: a peer with the wrong swarm key and a
peer putting garbage are ignored and counted while the honest maps stay untouched; live MAVLink over
UDP with corrupted CRCs and a network camera that vanishes degrade the agent's status, never the agent."""
from __future__ import annotations

import os
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Self

import cv2
import pytest
from agent_harness import (
    BOUND_S,
    SETTLE_S,
    AgentProcess,
    Operator,
    converged,
    describe,
    expected_hash,
    free_port,
    held_blobs,
    record_fleet,
    running,
    settle,
    wait_for,
    write_key,
)

from drone_agent.runtime.mavlink_source import mavutil
from protocol import codec, models
from protocol.keys import digest_key, landmark_key

MAV = mavutil.mavlink


@pytest.fixture(scope="session")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return record_fleet(tmp_path_factory.getbasetemp() / "fleet")


def garbage_puts(honest_blob: bytes, wrong_key: bytes) -> list[tuple[str, bytes]]:
    """What a hostile peer puts on lm/ and digest/ keys: noise, forgeries, replays, oversize, bad keys."""
    forged = codec.encode(
        models.LandmarkDescriptor(origin="d000", seq=900, captured_at=1.0, position=(1.0, 2.0, 0.0),
                                  sigma=1.0, scheme="hsv888", histogram=bytes(512), density=0.5,
                                  has_image=False),
        wrong_key, swarm="itest")
    lying_digest = codec.encode(models.Digest(agent="evil", next_seq=5, held={"evil": 4, "d000": 999}),
                                wrong_key, swarm="itest")
    return [
        (landmark_key("itest", "evil", 0), os.urandom(300)),
        (landmark_key("itest", "d000", 901), b""),
        (landmark_key("itest", "d000", 900), forged),  # a forgery in an honest origin's name
        (landmark_key("itest", "d000", 902), honest_blob),  # a real descriptor replayed on another key
        (landmark_key("itest", "d000", 903), honest_blob[: len(honest_blob) // 2]),  # truncated
        (landmark_key("itest", "evil", 1), os.urandom(2 << 20)),  # oversized
        ("swarm/itest/lm/EVIL/x", os.urandom(64)),  # a key that does not parse
        (digest_key("itest", "evil"), os.urandom(100)),
        (digest_key("itest", "evil"), lying_digest),
        (digest_key("itest", "d001"), b"\x81\xa1v\x01"),  # msgpack, but no envelope, under an honest name
    ]


def test_wrong_key_peer_and_garbage_are_counted_and_leave_honest_maps_untouched(
    fleet: dict[str, Path], tmp_path: Path
) -> None:
    key_file, rogue_key_file = tmp_path / "swarm.key", tmp_path / "rogue.key"
    key, rogue_key = write_key(key_file), write_key(tmp_path / "rogue.key")
    seed = free_port()

    def agent(name: str, port: int, key_path: Path) -> AgentProcess:
        return AgentProcess(name, tmp_path / name, key_path, port, [seed],
                            camera=str(fleet[name] / "frames"), mavlink=str(fleet[name] / "flight.tlog"))

    honest = [agent("d000", seed, key_file), agent("d001", free_port(), key_file)]
    rogue = agent("d002", free_port(), rogue_key_file)
    with running([*honest, rogue]):
        for process in honest:
            process.start()
        with Operator(seed, key) as operator:
            before = settle(operator, honest)  # on the map of the full honest set
            hash_before = before["d000"].map_hash
            honest_blob = held_blobs(honest[0].state_dir)[("d000", 0)]

            rogue.start()
            puts = garbage_puts(honest_blob, rogue_key)
            for key_expr, payload in puts:
                operator.put(key_expr, payload)
            bad_request = codec.encode(models.SyncRequest(requester="evil", origin="d000",
                                                          ranges=(models.SeqRange(first=0, last=9),)),
                                       rogue_key, swarm="itest")
            for name in ("d000", "d001"):  # catch-up queries: noise, then a request signed with the wrong key
                assert operator.get_raw(f"swarm/itest/sync/{name}", os.urandom(200)) == []
                assert operator.get_raw(f"swarm/itest/sync/{name}", bad_request) == []
            rogue_done = wait_for(
                lambda: (s := operator.statuses(rogue_key).get("d002")) and converged({"d002": s}, [rogue]) and s,
                SETTLE_S)
            assert rogue_done, "the rogue agent did not finish its replay"
            floor = len(puts) + 2 + rogue_done.own_landmarks  # type: ignore[union-attr]

            def all_counted() -> dict[str, models.Status] | None:
                statuses = operator.statuses()
                ok = all(sum(statuses[n].rejected.values()) >= floor for n in ("d000", "d001") if n in statuses)
                return statuses if ok and len(statuses) >= 2 else None

            after = wait_for(all_counted, BOUND_S)
            assert after, f"rejections not counted (need >= {floor}): {describe(operator.statuses())}"
            maps = operator.maps()
            print(f"\nafter {len(puts)} garbage puts and rogue d002: {describe(after)}")  # type: ignore[arg-type]
        for name in ("d000", "d001"):
            status = after[name]  # type: ignore[index]
            assert status.map_hash == hash_before, describe(after)  # type: ignore[arg-type]
            assert (status.own_landmarks, status.peer_landmarks) == (
                before[name].own_landmarks, before[name].peer_landmarks)
            assert status.rejected.get("bad_mac", 0) >= rogue_done.own_landmarks  # type: ignore[union-attr]
            assert maps[name].map_hash == hash_before
        assert "d002" not in maps  # its map is signed with the wrong key: the operator cannot read it either
        for process in [*honest, rogue]:
            assert process.terminate() == 0, process.log_text()[-2000:]
    for process in honest:
        warnings = [line for line in process.log_text().splitlines() if "dropped input from peer=" in line]
        by_peer = [line.split("peer=")[1].split()[0] for line in warnings]
        assert len(by_peer) == len(set(by_peer)), warnings  # logged once per peer per minute, not per message
        blobs = held_blobs(process.state_dir)
        assert {origin for origin, _ in blobs} == {"d000", "d001"}
        assert expected_hash(blobs, key) == hash_before


class MjpegCamera:
    """A network camera: MJPEG over HTTP on 127.0.0.1, 10 frames a second, that can be unplugged."""

    def __init__(self, frames: list[bytes], port: int) -> None:
        self.frames = frames
        self.port = port
        self.url = f"http://127.0.0.1:{port}/cam.mjpg"
        self.shown = 0
        self._unplugged = threading.Event()
        self._server: ThreadingHTTPServer | None = None

    def plug(self) -> None:
        camera = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                try:
                    while not camera._unplugged.is_set():
                        jpeg = camera.frames[camera.shown % len(camera.frames)]
                        camera.shown += 1  # a camera that comes back sees new ground, not a rerun
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n"
                                         % len(jpeg) + jpeg + b"\r\n")
                        time.sleep(0.1)
                except OSError:
                    pass

            def log_message(self, *args: object) -> None:
                pass

        self._unplugged.clear()
        server = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        server.daemon_threads = True
        self._server = server
        threading.Thread(target=server.serve_forever, name="mjpeg", daemon=True).start()

    def unplug(self) -> None:
        self._unplugged.set()
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None


class FakeAutopilot:
    """An autopilot on udpout at 20 Hz: heartbeat, attitude, local position, and CRC-corrupted packets
    (every round in `garbage_only` mode, every third round otherwise)."""

    def __init__(self, port: int) -> None:
        self.link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
        self.mav = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
        self.garbage_only = False
        self.corrupted = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="autopilot", daemon=True)
        self._t0 = time.monotonic()

    def _pack(self, msg: object, corrupt: bool = False) -> bytes:
        data = bytearray(msg.pack(self.mav))  # type: ignore[attr-defined]
        self.mav.seq = (self.mav.seq + 1) % 256
        if corrupt:
            data[-1] ^= 0xFF
            self.corrupted += 1
        return bytes(data)

    def _run(self) -> None:
        rounds = 0
        while not self._stop.wait(0.05):
            t_ms = int((time.monotonic() - self._t0) * 1000)
            attitude = MAV.MAVLink_attitude_message(t_ms, 0.01, -0.02, 0.5, 0, 0, 0)
            if not self.garbage_only:
                self.link.write(self._pack(MAV.MAVLink_heartbeat_message(
                    MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)))
                self.link.write(self._pack(attitude))
                self.link.write(self._pack(MAV.MAVLink_local_position_ned_message(
                    t_ms, 0.5 * t_ms / 1000, 0.0, -60.0, 0.5, 0.0, 0.0)))
            if self.garbage_only or rounds % 3 == 0:
                self.link.write(self._pack(attitude, corrupt=True))
            rounds += 1

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.link.close()


def test_live_mavlink_with_bad_crcs_and_a_vanishing_camera_degrade_the_status_and_recover(
    fleet: dict[str, Path], tmp_path: Path
) -> None:
    key = write_key(tmp_path / "swarm.key")
    frames = [cv2.imencode(".jpg", cv2.imread(str(path)))[1].tobytes()
              for path in sorted((fleet["d000"] / "frames").iterdir())]
    camera = MjpegCamera(frames, free_port())
    udp_port = free_port(socket.SOCK_DGRAM)
    agent = AgentProcess("d000", tmp_path / "d000", tmp_path / "swarm.key", free_port(), [],
                         camera=camera.url, mavlink=f"udpin:127.0.0.1:{udp_port}",
                         extra={"mavlink": {"silence_timeout_s": 1.0}})

    def sources(operator: Operator) -> dict[str, models.SourceHealth]:
        status = operator.statuses().get("d000")
        return dict(status.sources) if status is not None else {}

    def healthy(operator: Operator) -> dict[str, models.SourceHealth] | None:
        found = sources(operator)
        return found if found and all(h.ok for h in found.values()) else None

    camera.plug()
    try:
        with running([agent]), FakeAutopilot(udp_port) as autopilot:
            agent.start()
            with Operator(agent.port, key) as operator:
                def own_landmarks() -> int:
                    status = operator.statuses().get("d000")
                    return status.own_landmarks if status is not None else 0

                assert wait_for(lambda: healthy(operator), BOUND_S), sources(operator)
                status = operator.statuses()["d000"]
                assert status.position is not None and status.position[2] == pytest.approx(-60.0)
                assert wait_for(lambda: own_landmarks() > 0, BOUND_S)  # live frames paired with live poses

                camera.unplug()  # the camera vanishes, and the autopilot's link carries only bad CRCs
                autopilot.garbage_only = True
                degraded = wait_for(lambda: (h := sources(operator)) and not h["camera"].ok
                                    and not h["mavlink"].ok and h, BOUND_S)
                assert degraded, sources(operator)
                assert degraded["camera"].detail.startswith("degraded")  # type: ignore[index]
                assert degraded["mavlink"].detail.startswith("degraded")  # type: ignore[index]
                assert agent.running
                own_while_degraded = own_landmarks()

                camera.plug()  # both come back: the agent resumes by itself
                autopilot.garbage_only = False
                recovered = wait_for(lambda: healthy(operator), BOUND_S)
                assert recovered, sources(operator)
                assert recovered["camera"].detail == "ok"  # type: ignore[index]  # no stale error once healthy
                assert wait_for(lambda: own_landmarks() > own_while_degraded, BOUND_S)  # and maps again
                assert autopilot.corrupted > 0
                print(f"\nrecovered: {describe(operator.statuses())}")
            assert agent.terminate() == 0, agent.log_text()[-2000:]
    finally:
        camera.unplug()
    assert "camera degraded" in agent.log_text()
