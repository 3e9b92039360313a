"""The fake autopilot: pure telemetry values in the start frame, and the real MAVLink 2 UDP stream."""
from __future__ import annotations

import itertools
import math
import socket
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from tools.swarm_sim.autopilot import (AutopilotNoise, DriftWalk, FakeAutopilot, StreamRates, TelemetryModel,
                                       start_frame_for, tick_schedule)
from drone_agent.navigation.rotation import wrap_angle
from tools.swarm_sim.frames import StartFrame
from tools.swarm_sim.layout import area_layout
from tools.swarm_sim.routes import assign_routes, route_through

from pymavlink import mavutil  # noqa: E402  (after tools.swarm_sim.autopilot set MAVLINK20)

SILENT = AutopilotNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _route():
    return assign_routes(area_layout(2), seed=3, duration_s=120.0)[0]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_noise_free_telemetry_is_the_true_route_seen_from_the_start_frame() -> None:
    route = _route()
    start = StartFrame(400.0, 300.0, math.radians(130.0))
    model = TelemetryModel.create(route, start, SILENT, np.random.default_rng(0), horizon_s=200.0)
    rng = np.random.default_rng(1)
    for t in (0.0, 17.3, 55.0, 101.25):
        pose = route.pose_at(t)
        local = model.local_position_ned(pose, rng)
        world = start.to_world(np.array([local["x"], local["y"], local["z"]]))
        assert np.allclose(world, pose.position, atol=1e-9)
        speed_local = math.hypot(local["vx"], local["vy"])
        assert speed_local == pytest.approx(math.hypot(*pose.velocity[:2]), abs=1e-9)
        attitude = model.attitude(pose, rng)
        assert attitude["yaw"] == pytest.approx(wrap_angle(pose.yaw - start.yaw_rad), abs=1e-9)
        assert (attitude["roll"], attitude["pitch"]) == pytest.approx((pose.roll, pose.pitch), abs=1e-12)
        assert attitude["time_boot_ms"] == int(t * 1000)
        imu = model.highres_imu(pose, rng)
        assert [imu["xacc"], imu["yacc"], imu["zacc"]] == pytest.approx(list(pose.specific_force_body), abs=1e-12)
        assert imu["pressure_alt"] == pytest.approx(route.altitude_m)
        assert imu["xmag"] == imu["ymag"] == imu["zmag"] == 0.0, "a magnetometer would leak true north"


def test_start_frame_is_under_the_drone_at_boot_with_a_random_yaw() -> None:
    route = _route()
    start = start_frame_for(route, np.random.default_rng(5))
    model = TelemetryModel.create(route, start, SILENT, np.random.default_rng(0), horizon_s=10.0)
    local = model.local_position_ned(route.pose_at(0.0), np.random.default_rng(0))
    assert (local["x"], local["y"]) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert local["z"] == pytest.approx(-route.altitude_m)
    yaws = [start_frame_for(route, np.random.default_rng(seed)).yaw_rad for seed in range(50)]
    assert max(yaws) - min(yaws) > math.pi


def test_imu_carries_a_fixed_bias_plus_white_noise() -> None:
    noise = AutopilotNoise(accel_noise=0.05, accel_bias=0.1)
    route = route_through("hover", np.array([[0.0, 0.0], [1.0, 0.0]]), 1.0, 80.0)
    model = TelemetryModel.create(route, StartFrame(0.0, 0.0, 0.0), noise, np.random.default_rng(8), 10.0)
    rng = np.random.default_rng(9)
    pose = route.pose_at(0.0)
    samples = np.array([[m["xacc"], m["yacc"], m["zacc"]] for m in
                        (model.highres_imu(pose, rng) for _ in range(2000))])
    truth = pose.specific_force_body
    assert np.allclose(samples.mean(axis=0) - truth, model.accel_bias, atol=0.01)
    assert np.linalg.norm(model.accel_bias) > 0.01
    assert samples.std(axis=0) == pytest.approx([0.05] * 3, rel=0.15)


def test_drift_is_a_seeded_random_walk_growing_like_sqrt_time() -> None:
    noise = AutopilotNoise(drift_per_sqrt_s=0.05)
    walk = DriftWalk.create(np.random.default_rng(2), noise, horizon_s=100.0)
    same = DriftWalk.create(np.random.default_rng(2), noise, horizon_s=100.0)
    assert np.array_equal(walk.offsets, same.offsets)
    assert np.allclose(walk.at(0.0), 0.0) and np.allclose(walk.at(-5.0), 0.0)
    assert np.allclose(walk.at(100.0), walk.at(1000.0))
    assert np.allclose(walk.at(2.5), 0.5 * (walk.offsets[2] + walk.offsets[3]))
    assert walk.max_abs_between(500.0, 600.0) == pytest.approx(float(np.linalg.norm(walk.offsets[-1, :2])))
    inside = max(float(np.linalg.norm(walk.at(t)[:2])) for t in np.linspace(10.0, 20.0, 101))
    assert inside <= walk.max_abs_between(10.0, 20.0) + 1e-12
    ends = np.array([DriftWalk.create(np.random.default_rng(s), noise, 100.0).at(100.0)[0] for s in range(400)])
    assert ends.std() == pytest.approx(0.05 * 10.0, rel=0.15)


def _collect(port: int, seconds: float) -> list[Any]:
    receiver = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    try:
        messages = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            msg = receiver.recv_match(blocking=True, timeout=0.2)
            if msg is not None and msg.get_type() != "BAD_DATA":
                messages.append(msg)
        return messages
    finally:
        receiver.close()


def _heard_while_streaming(autopilot: FakeAutopilot, listen: Callable[[], list[Any]]) -> list[Any]:
    """Run `listen()` in a thread bound before the autopilot starts, stream until it returns, then stop."""
    collector: dict[str, list[Any]] = {}
    reader = threading.Thread(target=lambda: collector.setdefault("heard", listen()))
    reader.start()
    time.sleep(0.3)  # the receiver binds first; a UDP sender to a closed port just loses datagrams
    autopilot.start()
    try:
        reader.join(15.0)
    finally:
        autopilot.stop.set()
        autopilot.join(5.0)
    return collector["heard"]


def test_udp_stream_has_the_promised_messages_rates_and_frame() -> None:
    route = _route()
    start = StartFrame(350.0, 280.0, math.radians(-70.0))
    noise = AutopilotNoise(drift_per_sqrt_s=0.2)
    model = TelemetryModel.create(route, start, noise, np.random.default_rng(4), horizon_s=200.0)
    port = _free_udp_port()

    def clock() -> float:
        return time.monotonic() + 5000.0

    rates = StreamRates(heartbeat=1.0, attitude=20.0, highres_imu=50.0, local_position_ned=20.0)
    stop = threading.Event()
    autopilot = FakeAutopilot(model, f"udpout:127.0.0.1:{port}", stop, system_id=17, rates=rates,
                              clock=clock, boot_time=clock() - 30.0, seed=6)
    heard = _heard_while_streaming(autopilot, lambda: _collect(port, 2.5))
    assert not autopilot.thread.is_alive()
    by_type: dict[str, list[Any]] = defaultdict(list)
    for msg in heard:
        by_type[msg.get_type()].append(msg)
    assert set(rates.as_dict()) <= set(by_type)
    assert all(msg.get_srcSystem() == 17 for msg in heard)
    assert all(msg.get_msgbuf()[0] == 0xFD for msg in heard), "expected MAVLink 2 frames"
    for name, rate in rates.as_dict().items():
        if name == "HEARTBEAT":
            assert len(by_type[name]) >= 1
            continue
        stamps = [m.time_boot_ms if name != "HIGHRES_IMU" else m.time_usec / 1000 for m in by_type[name]]
        span_s = (max(stamps) - min(stamps)) / 1000.0
        assert (len(stamps) - 1) / span_s == pytest.approx(rate, rel=0.2), name
        assert Counter(stamps).most_common(1)[0][1] == 1, f"{name} repeats a timestamp"
    first = by_type["LOCAL_POSITION_NED"][0]
    assert 30_000 <= first.time_boot_ms <= 32_000, "time_boot_ms must come from the injected clock"
    heartbeat = by_type["HEARTBEAT"][0]
    assert heartbeat.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    worst = 0.0
    for msg in by_type["LOCAL_POSITION_NED"]:
        t = msg.time_boot_ms / 1000.0
        world = start.to_world(np.array([msg.x, msg.y, msg.z]))
        error = float(np.linalg.norm(world[:2] - route.pose_at(t).position[:2]))
        bound = model.drift.max_abs_between(t - 1.0, t + 1.0) + 6 * noise.position_noise + 0.001 * 12.0
        assert error <= bound, (t, error, bound)
        worst = max(worst, error)
    assert worst > 0.0
    for msg in by_type["ATTITUDE"]:
        pose = route.pose_at(msg.time_boot_ms / 1000.0)
        assert abs(wrap_angle(msg.yaw + start.yaw_rad - pose.yaw)) < 0.01


def test_autopilot_keeps_streaming_while_nobody_listens_and_a_late_receiver_hears_it() -> None:
    model = TelemetryModel.create(_route(), StartFrame(0.0, 0.0, 0.0), AutopilotNoise(), np.random.default_rng(0),
                                  60.0)
    port = _free_udp_port()
    stop = threading.Event()
    autopilot = FakeAutopilot(model, f"udpout:127.0.0.1:{port}", stop, system_id=3)
    autopilot.start()
    try:
        deadline = time.monotonic() + 10.0
        while autopilot.sent["ATTITUDE"] < 10 and time.monotonic() < deadline:
            stop.wait(0.05)  # nobody is bound: datagrams are lost, ICMP errors must not kill the thread
        assert autopilot.sent["ATTITUDE"] >= 10 and autopilot.thread.is_alive()
        heard = _collect(port, 1.0)
    finally:
        stop.set()
        autopilot.join(5.0)
    assert not autopilot.thread.is_alive()
    assert {"ATTITUDE", "LOCAL_POSITION_NED", "HIGHRES_IMU"} <= {m.get_type() for m in heard}


def test_a_landed_autopilot_streams_at_its_ground_rates() -> None:
    model = TelemetryModel.create(_route(), StartFrame(0.0, 0.0, 0.0), SILENT, np.random.default_rng(0), 60.0)
    port = _free_udp_port()
    stop = threading.Event()
    boot = time.monotonic()
    ground = StreamRates(heartbeat=1.0, attitude=2.0, highres_imu=2.0, local_position_ned=2.0)
    autopilot = FakeAutopilot(model, f"udpout:127.0.0.1:{port}", stop, system_id=5, boot_time=boot,
                              rates=StreamRates(attitude=20.0), landing=boot + 1.5, ground_rates=ground)
    heard = _heard_while_streaming(autopilot, lambda: _collect(port, 5.0))
    stamps = np.array([m.time_boot_ms / 1000.0 for m in heard if m.get_type() == "ATTITUDE"])
    flying = stamps[stamps < 1.4]
    landed = stamps[stamps >= 2.6]  # the switch comes at the first batch of ticks after landing
    assert len(flying) >= 15 and np.all(np.diff(flying) < 0.1)
    assert len(landed) >= 2 and np.all(np.diff(landed) == pytest.approx(0.5, abs=0.01))


def test_autopilot_rejects_bad_settings() -> None:
    model = TelemetryModel.create(_route(), StartFrame(0.0, 0.0, 0.0), SILENT, np.random.default_rng(0), 10.0)
    with pytest.raises(ValueError):
        FakeAutopilot(model, "udpout:127.0.0.1:9", threading.Event(), system_id=0)
    with pytest.raises(ValueError):
        FakeAutopilot(model, "udpout:127.0.0.1:9", threading.Event(), rates=StreamRates(attitude=0.0))
    with pytest.raises(ValueError):
        FakeAutopilot(model, "udpout:127.0.0.1:9", threading.Event(), ground_rates=StreamRates(heartbeat=0.0))


def test_tick_schedule_keeps_every_rate_exact_and_orients_before_positions() -> None:
    rates = StreamRates(heartbeat=1.0, attitude=20.0, highres_imu=50.0, local_position_ned=20.0)
    ticks = []
    for offset, names in tick_schedule(rates):
        if offset >= 10.0:
            break
        ticks.append((offset, names))
    offsets = [offset for offset, _ in ticks]
    assert offsets == sorted(set(offsets)), "one tick per instant, in time order"
    counts = Counter(name for _, names in ticks for name in names)
    assert counts == {"HEARTBEAT": 10, "ATTITUDE": 200, "HIGHRES_IMU": 500, "LOCAL_POSITION_NED": 200}
    assert ticks[0] == (0.0, ("HEARTBEAT", "ATTITUDE", "HIGHRES_IMU", "LOCAL_POSITION_NED"))
    assert ticks[1] == (0.02, ("HIGHRES_IMU",))
    assert all(names.index("ATTITUDE") < names.index("LOCAL_POSITION_NED") for _, names in ticks
               if "LOCAL_POSITION_NED" in names)


def _datagrams(port: int, seconds: float) -> list[bytes]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))
        sock.settimeout(0.2)
        received = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                received.append(sock.recv(65535))
            except TimeoutError:
                continue
        return received


def test_each_tick_leaves_as_one_datagram_of_consecutive_packets_from_one_instant() -> None:
    model = TelemetryModel.create(_route(), StartFrame(0.0, 0.0, 0.0), AutopilotNoise(), np.random.default_rng(0),
                                  60.0)
    port = _free_udp_port()
    stop = threading.Event()
    autopilot = FakeAutopilot(model, f"udpout:127.0.0.1:{port}", stop, system_id=9,
                              rates=StreamRates(heartbeat=1.0, attitude=10.0, highres_imu=10.0, local_position_ned=10.0))
    datagrams = _heard_while_streaming(autopilot, lambda: _datagrams(port, 2.5))
    parser = mavutil.mavlink.MAVLink(None)
    seqs = []
    assert len(datagrams) >= 15
    for datagram in datagrams:
        messages = parser.parse_buffer(datagram) or []
        assert parser.total_receive_errors == 0 and parser.buf_len() == 0, "whole packets, good CRCs"
        kinds = [m.get_type() for m in messages]
        assert kinds in (["ATTITUDE", "HIGHRES_IMU", "LOCAL_POSITION_NED"],
                         ["HEARTBEAT", "ATTITUDE", "HIGHRES_IMU", "LOCAL_POSITION_NED"])
        by_kind = {m.get_type(): m for m in messages}
        assert by_kind["ATTITUDE"].time_boot_ms == by_kind["LOCAL_POSITION_NED"].time_boot_ms
        assert abs(by_kind["HIGHRES_IMU"].time_usec / 1000 - by_kind["ATTITUDE"].time_boot_ms) <= 1
        assert all(m.get_srcSystem() == 9 for m in messages)
        seqs.extend(m.get_seq() for m in messages)
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs)), "no packet lost or repeated"
    assert autopilot.skipped == Counter()


def test_a_stalled_autopilot_drops_stale_ticks_instead_of_bursting_them() -> None:
    model = TelemetryModel.create(_route(), StartFrame(0.0, 0.0, 0.0), SILENT, np.random.default_rng(0), 60.0)
    started = time.monotonic()

    def clock() -> float:  # the process stalls for 3 s, 0.3 s after the start
        now = time.monotonic()
        return now + (3.0 if now - started > 0.3 else 0.0)

    stop = threading.Event()
    autopilot = FakeAutopilot(model, f"udpout:127.0.0.1:{_free_udp_port()}", stop, clock=clock,
                              rates=StreamRates(heartbeat=1.0, attitude=10.0, highres_imu=10.0, local_position_ned=10.0))
    autopilot.start()
    try:
        stop.wait(1.5)
    finally:
        stop.set()
        autopilot.join(5.0)
    assert not autopilot.thread.is_alive()
    assert autopilot.skipped["ATTITUDE"] >= 25, "the stalled 3 s were dropped"
    assert autopilot.sent["ATTITUDE"] <= 10 * 1.5 + 3, "what was sent kept the real rate"
