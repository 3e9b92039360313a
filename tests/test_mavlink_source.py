"""The MAVLink adapter on real bytes: a fake autopilot over UDP/TCP on 127.0.0.1, and hostile .tlogs."""
from __future__ import annotations

import asyncio
import math
import os
import random
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent_harness import free_port
from drone_agent.navigation.autopilot import AutopilotEstimator
from drone_agent.navigation.dead_reckoning import DeadReckoning
from drone_agent.runtime.mavlink_source import LinkState, LinkStats, MavlinkSource, iter_messages, mavutil, replay_wait

MAV = mavutil.mavlink


def telemetry(k: int) -> list[Any]:
    """One round of what an autopilot streams: heartbeat, attitude, IMU, local position."""
    t_ms = 1000 + 10 * k
    return [
        MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3),
        MAV.MAVLink_attitude_message(t_ms, 0.01, -0.02, 1.0, 0, 0, 0),
        MAV.MAVLink_highres_imu_message(t_ms * 1000, 0.1, 0.0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x1FFF),
        MAV.MAVLink_local_position_ned_message(t_ms, 0.05 * k, 0.0, -20.0, 5.0, 0.0, 0.0),
    ]


class Packer:
    """Wire bytes of messages from one system, with running sequence numbers."""

    def __init__(self) -> None:
        self.mav = MAV.MAVLink(None, srcSystem=1, srcComponent=1)

    def pack(self, msg: Any) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def corrupt(self, msg: Any) -> bytes:
        """A packet whose CRC no longer matches (last byte flipped)."""
        data = bytearray(self.pack(msg))
        data[-1] ^= 0xFF
        return bytes(data)


def write_tlog(path: Path, records: list[tuple[float, bytes]]) -> Path:
    """A .tlog as pymavlink writes it: 8-byte big-endian microseconds, then the packet."""
    path.write_bytes(b"".join(struct.pack(">Q", int(t * 1e6)) + data for t, data in records))
    return path


async def until(condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Poll a condition on the loop, a bounded number of times."""
    for _ in range(int(timeout_s / 0.02)):
        if condition():
            return True
        await asyncio.sleep(0.02)
    return condition()


class Collector:
    """on_batch/on_state sinks that check they run on the loop thread."""

    def __init__(self) -> None:
        self.messages: list[Any] = []
        self.batch_sizes: list[int] = []
        self.states: list[LinkState] = []
        self.loop_thread = threading.get_ident()
        self.wrong_thread = 0

    def on_batch(self, batch: list[Any]) -> None:
        self.wrong_thread += threading.get_ident() != self.loop_thread
        self.messages.extend(batch)
        self.batch_sizes.append(len(batch))

    def on_state(self, state: LinkState) -> None:
        self.states.append(state)


def send_udp_stream(port: int, rounds: range, corrupt_every: int) -> int:
    """A fake autopilot on udpout: `rounds` telemetry rounds, plus a CRC-corrupted ATTITUDE every few."""
    autopilot = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
    packer = Packer()
    corrupted = 0
    try:
        for k in rounds:
            for msg in telemetry(k):
                autopilot.write(packer.pack(msg))
            if k % corrupt_every == 0:
                autopilot.write(packer.corrupt(MAV.MAVLink_attitude_message(0, 9.0, 9.0, 9.0, 0, 0, 0)))
                corrupted += 1
    finally:
        autopilot.close()
    return corrupted


def test_udp_stream_arrives_in_batches_with_crc_errors_counted_and_silence_noticed() -> None:
    port = free_port(socket.SOCK_DGRAM)

    async def scenario() -> None:
        sink = Collector()
        source = MavlinkSource(f"udpin:127.0.0.1:{port}", asyncio.get_running_loop(), sink.on_batch,
                               on_state=sink.on_state, silence_s=0.3, reconnect_after_s=30.0)
        source.start()
        sent_from = time.time()
        try:
            assert await until(lambda: source.stats.connects == 1)
            corrupted = await asyncio.to_thread(send_udp_stream, port, range(50), 10)
            assert await until(lambda: len(sink.messages) >= 200)
            assert await until(lambda: source.state is LinkState.DEGRADED)  # the autopilot went quiet
            more = await asyncio.to_thread(send_udp_stream, port, range(50, 55), 1)
            assert await until(lambda: len(sink.messages) >= 220 and source.state is LinkState.LIVE)
        finally:
            await asyncio.to_thread(source.stop)
        received_by = time.time()
        kinds = Counter(m.get_type() for m in sink.messages)
        assert kinds == {"HEARTBEAT": 55, "ATTITUDE": 55, "HIGHRES_IMU": 55, "LOCAL_POSITION_NED": 55}
        stamps = [m._timestamp for m in sink.messages]  # the host receive time PoseFeed needs
        assert all(isinstance(t, float) and sent_from <= t <= received_by for t in stamps)
        assert stamps == sorted(stamps)
        assert all(m.roll != 9.0 for m in sink.messages if m.get_type() == "ATTITUDE")
        assert source.stats.bad_data == corrupted + more == 10
        assert source.stats.receive_errors == 10
        assert source.stats.messages == 220 and source.stats.dropped == 0
        assert len(sink.batch_sizes) == source.stats.batches and sum(sink.batch_sizes) == 220
        assert sink.wrong_thread == 0
        assert sink.states[:3] == [LinkState.LIVE, LinkState.DEGRADED, LinkState.LIVE]
        assert sink.states[-1] is LinkState.STOPPED
        autopilot, dead_reckoning = AutopilotEstimator(), DeadReckoning()
        poses = [p for m in sink.messages if (p := autopilot.update(m)) is not None]
        imu_poses = [p for m in sink.messages if (p := dead_reckoning.update(m)) is not None]
        assert len(poses) == 55 and len(imu_poses) == 55
        assert poses[-1].north == pytest.approx(0.05 * 54)

    asyncio.run(scenario())


def test_tcp_link_is_retried_with_backoff_until_the_autopilot_appears() -> None:
    port = free_port(socket.SOCK_STREAM)
    packer = Packer()
    payload = b"".join(packer.pack(m) for k in range(20) for m in telemetry(k))

    def serve_once(server: socket.socket) -> None:
        conn, _ = server.accept()
        with conn:
            conn.sendall(payload)
            conn.recv(1)  # hold the connection until the client goes away

    async def scenario() -> None:
        sink = Collector()
        source = MavlinkSource(f"tcp:127.0.0.1:{port}", asyncio.get_running_loop(), sink.on_batch,
                               on_state=sink.on_state, backoff_s=(0.02, 0.1))
        source.start()
        try:
            assert await until(lambda: source.stats.connect_failures >= 3)
            assert source.state is LinkState.DEGRADED and source.stats.connects == 0
            with socket.create_server(("127.0.0.1", port)) as server:
                server_thread = threading.Thread(target=serve_once, args=(server,), daemon=True)
                server_thread.start()
                assert await until(lambda: len(sink.messages) >= 80)
                assert source.state is LinkState.LIVE and source.stats.connects == 1
        finally:
            await asyncio.to_thread(source.stop)
        await asyncio.to_thread(server_thread.join, 5.0)
        assert not server_thread.is_alive()
        assert [m.get_type() for m in sink.messages[:4]] == ["HEARTBEAT", "ATTITUDE", "HIGHRES_IMU", "LOCAL_POSITION_NED"]

    asyncio.run(scenario())


def test_bad_connection_strings_fail_clearly_without_retrying(tmp_path: Path) -> None:
    async def scenario() -> None:
        sink = Collector()
        bad = MavlinkSource("udpin:nowhere", asyncio.get_running_loop(), sink.on_batch, on_state=sink.on_state)
        missing = MavlinkSource(str(tmp_path / "absent.tlog"), asyncio.get_running_loop(), sink.on_batch)
        bad.start()
        missing.start()
        assert await until(lambda: bad.finished and missing.finished)
        assert bad.error is not None and "host:port" in bad.error
        assert missing.state is LinkState.FINISHED and missing.stats.connect_failures == 1
        assert sink.messages == []

    asyncio.run(scenario())
    with pytest.raises(ValueError, match="replay_speed"):
        MavlinkSource("x.tlog", asyncio.new_event_loop(), print, replay_speed=0)
    with pytest.raises(FileNotFoundError, match="absent"):
        list(iter_messages(str(tmp_path / "absent.tlog")))


def replay(url: str, **options: Any) -> tuple[Collector, MavlinkSource]:
    async def scenario() -> tuple[Collector, MavlinkSource]:
        sink = Collector()
        source = MavlinkSource(url, asyncio.get_running_loop(), sink.on_batch, on_state=sink.on_state, **options)
        source.start()
        try:
            assert await until(lambda: source.finished, 60.0)
            await asyncio.sleep(0)  # let the last scheduled delivery run
            assert await until(lambda: sum(sink.batch_sizes) == source.stats.messages)
        finally:
            await asyncio.to_thread(source.stop)
        return sink, source

    return asyncio.run(scenario())


def test_fast_replay_of_the_sitl_log_loses_nothing_even_with_a_tiny_queue(mavlink_dir: Path) -> None:
    log = str(mavlink_dir / "sitl-vtol.tlog")
    expected = [m.get_type() for m in iter_messages(log)]
    sink, source = replay(log, max_pending=8)
    assert [m.get_type() for m in sink.messages] == expected
    assert source.stats.dropped == 0 and max(sink.batch_sizes) <= 8
    assert source.stats.batches < source.stats.messages / 2  # one wake-up per batch, not per message
    assert sink.states[-1] is LinkState.FINISHED


def test_paced_replay_delivers_in_order_and_reanchors_on_corrupt_stamps(tmp_path: Path) -> None:
    packer = Packer()
    stamps = [1000.0 + 0.01 * k for k in range(10)] + [9e9, 1000.2, 1000.21]  # a far-future stamp, then back
    records = [(t, packer.pack(MAV.MAVLink_attitude_message(k, 0, 0, 0.1 * k, 0, 0, 0))) for k, t in enumerate(stamps)]
    sink, source = replay(str(write_tlog(tmp_path / "paced.tlog", records)), replay_speed=1.0)
    assert [m.time_boot_ms for m in sink.messages] == list(range(len(stamps)))
    assert source.stats.timestamp_jumps == 2


def test_replay_wait_is_pure_arithmetic() -> None:
    wait, anchor = replay_wait(100.0, None, 5.0, 2.0, 5.0)
    assert (wait, anchor) == (0.0, (100.0, 5.0))
    assert replay_wait(101.0, anchor, 5.1, 2.0, 5.0) == (pytest.approx(0.4), anchor)  # due at 5.5
    assert replay_wait(101.0, anchor, 6.0, 2.0, 5.0) == (0.0, anchor)  # late: no wait, same anchor
    assert replay_wait(99.0, anchor, 6.0, 2.0, 5.0) == (0.0, (99.0, 6.0))  # went back: re-anchor
    assert replay_wait(200.0, anchor, 6.0, 2.0, 5.0) == (0.0, (200.0, 6.0))  # 50 s ahead: re-anchor


def flipped_copy(data: bytes, dst: Path, flips: int, seed: int) -> Path:
    corrupted = bytearray(data)
    for i in random.Random(seed).sample(range(len(corrupted)), flips):
        corrupted[i] ^= 0xFF
    dst.write_bytes(bytes(corrupted))
    return dst


def run_estimators(log: Path) -> tuple[LinkStats, AutopilotEstimator, DeadReckoning, int]:
    stats = LinkStats()
    autopilot, dead_reckoning = AutopilotEstimator(), DeadReckoning()
    poses = 0
    for msg in iter_messages(str(log), stats):
        poses += autopilot.update(msg) is not None
        dead_reckoning.update(msg)
    return stats, autopilot, dead_reckoning, poses


def test_flipped_bytes_in_the_sitl_log_are_counted_never_raised(mavlink_dir: Path, tmp_path: Path) -> None:
    head = (mavlink_dir / "sitl-vtol.tlog").read_bytes()[:300_000]  # ~60 s of flight keeps the test short
    clean, _, _, clean_poses = run_estimators(write_bytes(tmp_path / "head.tlog", head))
    bad = flipped_copy(head, tmp_path / "flipped.tlog", flips=600, seed=7)
    stats, autopilot, dead_reckoning, poses = run_estimators(bad)
    print(f"\n600 flipped bytes in 300 kB: {stats}; autopilot skipped {dict(autopilot.skipped)}, "
          f"IMU skipped {dict(dead_reckoning.skipped)}; poses {poses} of {clean_poses}")
    assert clean.bad_data == 0 and clean.receive_errors == 0
    assert stats.bad_data > 100 and stats.receive_errors >= stats.bad_data and stats.bad_bytes > 0
    assert 0.5 * clean.messages < stats.messages < clean.messages
    assert 0.5 * clean_poses < poses < clean_poses


def write_bytes(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def test_truncated_logs_end_cleanly(mavlink_dir: Path, tmp_path: Path) -> None:
    data = (mavlink_dir / "sitl-vtol.tlog").read_bytes()[:20_000]
    counts = {}
    for cut in (0, 5, 8 + 3, 10_007, 19_999, 20_000):
        stats, _, _, _ = run_estimators(write_bytes(tmp_path / f"cut{cut}.tlog", data[:cut]))
        assert stats.messages <= cut // 20  # a tlog record is at least 8 + 12 bytes
        counts[cut] = stats.messages
    assert counts[0] == counts[5] == counts[11] == 0
    assert 0 < counts[10_007] < counts[19_999] <= counts[20_000]


def test_nan_fields_on_the_wire_are_skipped_and_counted(tmp_path: Path) -> None:
    packer = Packer()
    msgs = [
        MAV.MAVLink_attitude_message(1000, 0.0, 0.0, 0.0, 0, 0, 0),
        MAV.MAVLink_highres_imu_message(1_000_000, 0.0, 0.0, -9.80665, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7),
        MAV.MAVLink_highres_imu_message(1_010_000, math.nan, 0.0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7),
        MAV.MAVLink_local_position_ned_message(1010, 1.0, math.inf, -5.0, 0, 0, 0),
        MAV.MAVLink_attitude_message(1020, math.nan, 0.0, 0.0, 0, 0, 0),
        MAV.MAVLink_local_position_ned_message(1030, 1.0, 2.0, -5.0, 0, 0, 0),
    ]
    log = write_tlog(tmp_path / "nan.tlog", [(1.0 + 0.01 * k, packer.pack(m)) for k, m in enumerate(msgs)])
    stats, autopilot, dead_reckoning, poses = run_estimators(log)
    assert stats.messages == 6 and stats.bad_data == 0  # valid packets carrying bad numbers
    assert dict(dead_reckoning.skipped) == {"non_finite": 2}
    assert dict(autopilot.skipped) == {"non_finite": 2}
    assert poses == 1


def test_a_link_sending_only_garbage_turns_degraded_and_still_stops() -> None:
    """Noise (a wrong baud rate, say) is bad data, not messages: the link is silent, and stop() works."""
    port = free_port(socket.SOCK_DGRAM)
    noise = random.Random(3)
    stop_noise = threading.Event()

    def spray() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop_noise.is_set():
                s.sendto(bytes([0xFD]) + noise.randbytes(200), ("127.0.0.1", port))
                stop_noise.wait(0.001)

    async def scenario() -> None:
        sink = Collector()
        source = MavlinkSource(f"udpin:127.0.0.1:{port}", asyncio.get_running_loop(), sink.on_batch,
                               on_state=sink.on_state, silence_s=0.2, reconnect_after_s=30.0)
        source.start()
        sprayer = threading.Thread(target=spray, daemon=True)
        try:
            assert await until(lambda: source.stats.connects == 1)
            sprayer.start()
            assert await until(lambda: source.stats.bad_data > 50 and source.state is LinkState.DEGRADED)
        finally:
            await asyncio.to_thread(source.stop)
            stop_noise.set()
            await asyncio.to_thread(sprayer.join, 5.0)
        assert source.finished and source.state is LinkState.STOPPED
        assert source.stats.messages == len(sink.messages)  # whatever noise passed a CRC is delivered

    asyncio.run(scenario())


def test_an_idle_reader_waits_for_its_silence_deadline_yet_stops_at_once() -> None:
    """No polling timer: a quiet link is noticed at silence_s, and stop() interrupts a long wait."""
    port = free_port(socket.SOCK_DGRAM)

    async def scenario() -> None:
        sink = Collector()
        source = MavlinkSource(f"udpin:127.0.0.1:{port}", asyncio.get_running_loop(), sink.on_batch,
                               on_state=sink.on_state, silence_s=0.3, reconnect_after_s=600.0, poll_s=600.0)
        source.start()
        try:
            assert await until(lambda: source.stats.connects == 1)
            await asyncio.to_thread(send_udp_stream, port, range(3), 100)
            assert await until(lambda: len(sink.messages) == 12)
            assert await until(lambda: source.state is LinkState.DEGRADED)
        finally:
            await asyncio.to_thread(source.stop, 5.0)
        assert source.finished, "stop() must not wait out a 600 s idle wait"
        assert sink.states == [LinkState.LIVE, LinkState.DEGRADED, LinkState.STOPPED]

    asyncio.run(scenario())


def test_unknown_message_ids_are_dropped_because_their_crc_cannot_be_checked(tmp_path: Path) -> None:
    """Random noise decodes as 'unknown id' messages about 3% of the time; they must not count as traffic."""
    payload = bytes(range(10))
    unknown = bytes([0xFD, len(payload), 0, 0, 0, 1, 1, 0xEE, 0xEE, 0x7F]) + payload + b"\x12\x34"
    good = Packer().pack(MAV.MAVLink_attitude_message(5, 0, 0, 0, 0, 0, 0))
    stats = LinkStats()
    log = write_tlog(tmp_path / "unknown.tlog", [(1.0, unknown), (1.1, good)])
    assert [m.get_type() for m in iter_messages(str(log), stats)] == ["ATTITUDE"]
    assert (stats.unknown, stats.messages, stats.bad_data) == (1, 1, 0)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=4000), seed_packets=st.integers(0, 20))
def test_fuzzed_logs_never_crash_the_reader_or_the_estimators(tmp_path: Path, data: bytes, seed_packets: int) -> None:
    """Random bytes, optionally spliced between valid records, go through reader and both estimators."""
    packer = Packer()
    good = b"".join(struct.pack(">Q", 10**6 + k) + packer.pack(m) for k in range(seed_packets) for m in telemetry(k))
    head = good[: len(good) // 2]
    before_noise = run_estimators(write_bytes(tmp_path / "head.tlog", head))[0].messages
    stats, *_ = run_estimators(write_bytes(tmp_path / "fuzz.tlog", head + data + good[len(head):]))
    assert stats.messages >= before_noise  # noise never takes back what was read before it


def test_a_log_cut_inside_a_new_message_type_still_replays(tmp_path: Path) -> None:
    """pymavlink's default mmap log reader crashes on this file; ours yields what is complete."""
    packer = Packer()
    whole = packer.pack(MAV.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0))
    cut = packer.pack(MAV.MAVLink_local_position_ned_message(1, 1, 2, 3, 0, 0, 0))[:-5]
    log = write_tlog(tmp_path / "cut-new-type.tlog", [(1.0, whole), (1.1, cut)])
    with pytest.raises(AttributeError):  # the reason open_connection avoids mavmmaplog
        mavutil.mavlink_connection(str(log))
    assert [m.get_type() for m in iter_messages(str(log))] == ["ATTITUDE"]


def test_the_mavlink_1_all_dialect_is_not_loaded_yet_mavlink_1_frames_still_parse() -> None:
    """mavutil's PyInstaller import of the v1 'all' dialect is refused; MAVLink 1 frames parse with v2's."""
    code = ("import sys; from drone_agent.runtime import mavlink_source as m; "
            "from pymavlink.dialects.v10 import ardupilotmega as v1; "
            "frame = v1.MAVLink(None, srcSystem=1).heartbeat_encode(2, 3, 4, 5, 6).pack(v1.MAVLink(None)); "
            "parser = m.mavutil.mavlink.MAVLink(None); parser.robust_parsing = True; "
            "msgs = parser.parse_buffer(frame); "
            "print(sys.modules.get('pymavlink.dialects.v10.all'), frame[0], msgs[0].get_type(), msgs[0].custom_mode)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=dict(os.environ, MAVLINK20="1")).stdout.split()
    assert out == ["None", str(0xFE), "HEARTBEAT", "5"]
