"""Benchmark the simulated hardware: world generation, nadir rendering, true poses and a fake autopilot.

Prints ms per rendered frame against a plain 640x480 BGR copy measured in the same run, the whole
simulated camera frame (true pose, render, exposure gain) and its share of a core at the scenario's
frame rate, the cost of one true pose (what each telemetry tick pays), the anonymous memory
before/after rendering from the memmap (it stays flat: the world is shared page cache, never copied),
the world file's pages one render maps in strips against the same window of a row-major copy, and
one fake autopilot's CPU per second at the scenario's telemetry rate against the bare cost of
packing and sending MAVLink.
    PYTHONPATH=. .venv/bin/python tools/bench_render.py --agents 50 --frames 300
"""
from __future__ import annotations

import argparse
import math
import socket
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from tools.swarm_sim.autopilot import FakeAutopilot, StreamRates, TelemetryModel, mavutil
from tools.swarm_sim.camera import SimCamera
from tools.swarm_sim.fleet import DronePlan, plan_fleet
from tools.swarm_sim.layout import area_layout
from tools.swarm_sim.render import Camera, ground_window, render
from tools.swarm_sim.routes import Route, TruePose, assign_routes
from tools.swarm_sim.scenario import Scenario
from tools.swarm_sim.world import World, WorldInfo, open_world, release_pages, world_info_for, write_world


def _anon_rss_mib() -> float:
    """This process's anonymous resident memory (MiB) from /proc, or NaN where /proc is absent."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("RssAnon:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def _mapped_mib(path: Path) -> float:
    """This process's resident pages of the file at `path` (MiB), from /proc/self/smaps."""
    resident, inside = 0, False
    for line in Path("/proc/self/smaps").read_text().splitlines():
        fields = line.split()
        if fields and "-" in fields[0] and not fields[0].endswith(":"):
            inside = fields[-1] == str(path)
        elif inside and fields[0] == "Rss:":
            resident += int(fields[1])
    return resident / 1024.0


def _pages_per_render(world: World, info: WorldInfo, world_path: Path, camera: Camera, poses: list[TruePose],
                      rows_path: Path) -> tuple[float, float]:
    """Mean MiB of the world file one render maps: (the strips, the same window of a row-major copy)."""
    np.save(rows_path, world.image())
    rows = np.load(rows_path, mmap_mode="r")
    strips_mib, rows_mib = [], []
    for pose in poses[:20]:
        world.release()
        render(world, info, camera, pose.position, pose.roll, pose.pitch, pose.yaw)
        strips_mib.append(_mapped_mib(world_path))
        release_pages(rows)
        c0, r0, c1, r1 = ground_window(info, camera, pose.position, pose.roll, pose.pitch, pose.yaw)[1]
        np.ascontiguousarray(rows[r0:r1, c0:c1])  # what render read before the strips
        rows_mib.append(_mapped_mib(rows_path))
    return float(np.mean(strips_mib)), float(np.mean(rows_mib))


def _per_call_ms(func: Callable[[int], object], repeats: int) -> float:
    """Mean wall milliseconds of func(i) over i = 0..repeats-1."""
    start = time.perf_counter()
    for i in range(repeats):
        func(i)
    return (time.perf_counter() - start) / repeats * 1e3


def _camera_frame_ms(world_path: Path, route: Route, camera: Camera, frames: int) -> float:
    """Mean wall ms of the drone's whole camera frame: true pose, render and exposure gain."""
    sim_camera = SimCamera(world_path, route, camera)
    return _per_call_ms(lambda i: sim_camera.frame_at(i / 10.0), frames)


def _autopilot_cpu(plan: DronePlan, seconds: float, hz: float) -> tuple[float, int, float]:
    """(CPU ms per streamed second, messages sent, CPU us per bare heartbeat_send) for one fake autopilot.

    It streams to a free loopback port nobody reads, the baseline is the bare MAVLink pack-and-send cost.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = int(probe.getsockname()[1])
    stop = threading.Event()
    autopilot = FakeAutopilot(plan.model, f"udpout:127.0.0.1:{port}", stop, rates=StreamRates(1.0, hz, hz, hz))
    cpu0 = time.process_time()
    autopilot.start()
    stop.wait(seconds)
    stop.set()
    autopilot.join(5.0)
    cpu_ms_per_s = (time.process_time() - cpu0) / seconds * 1e3
    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}")
    try:
        cpu0 = time.process_time()
        for _ in range(2000):
            link.mav.heartbeat_send(**TelemetryModel.heartbeat())
        bare_us = (time.process_time() - cpu0) / 2000 * 1e6
    finally:
        link.close()
    return cpu_ms_per_s, sum(autopilot.sent.values()), bare_us


def main(agents: int, frames: int, seed: int, width: int, height: int) -> None:
    cv2.setNumThreads(1)
    layout = area_layout(agents)
    info = world_info_for(layout, seed)
    with tempfile.TemporaryDirectory(prefix="bench-render-") as tmp:
        path = Path(tmp) / "world.npy"
        start = time.perf_counter()
        write_world(path, info)
        generation_s = time.perf_counter() - start
        world, info = open_world(path)
        print(f"world for {agents} drones: {info.width_px}x{info.height_px} px "
              f"({info.extent_east_m:.0f} x {info.extent_north_m:.0f} m, {world.strips.nbytes / 2**20:.0f} MiB) "
              f"generated in {generation_s:.2f} s")
        camera = Camera.from_hfov(width, height, 70.0)
        route = assign_routes(layout, seed, duration_s=frames / 10.0 + 10.0)[0]
        poses = [route.pose_at(i / 10.0) for i in range(frames)]
        source = np.random.default_rng(seed).integers(0, 256, (height, width, 3), np.uint8)
        render(world, info, camera, poses[0].position, poses[0].roll, poses[0].pitch, poses[0].yaw)
        anon_before = _anon_rss_mib()
        copy_ms = _per_call_ms(lambda i: source.copy(), max(frames, 200))
        render_ms = _per_call_ms(lambda i: render(world, info, camera, poses[i].position, poses[i].roll,
                                                  poses[i].pitch, poses[i].yaw), frames)
        anon_after = _anon_rss_mib()
        frame_ms = _camera_frame_ms(path, route, camera, frames)
        strips_mib, rows_mib = _pages_per_render(world, info, path, camera, poses, Path(tmp) / "rows.npy")
        pose_ms = _per_call_ms(lambda i: route.pose_at(i * 0.05), 2000)
    print(f"plain {width}x{height} copy: {copy_ms:.3f} ms/frame (baseline)")
    print(f"render {width}x{height} at {route.altitude_m:.0f} m: {render_ms:.2f} ms/frame "
          f"({render_ms / copy_ms:.1f}x the copy, {1e3 / render_ms:.0f} frames/s on one core)")
    fps, hz = Scenario().fps, Scenario().telemetry_hz
    print(f"camera frame (true pose + render + exposure): {frame_ms:.2f} ms = {frame_ms * fps / 10:.2f} % of a core "
          f"at {fps:g} fps")
    print(f"true pose (route.pose_at): {pose_ms * 1e3:.0f} us/call")
    print(f"anonymous RSS before/after {frames} renders: {anon_before:.1f} / {anon_after:.1f} MiB")
    print(f"world file mapped by one render: {strips_mib:.1f} MiB in strips, {rows_mib:.1f} MiB row-major "
          f"(baseline; {rows_mib / max(strips_mib, 1e-9):.1f}x)")
    cpu_ms, sent, bare_us = _autopilot_cpu(plan_fleet(agents, seed, 60.0)[0], seconds=3.0, hz=hz)
    per_msg_us = cpu_ms * 3.0 * 1e3 / max(1, sent)
    print(f"fake autopilot at {hz:g} Hz: {cpu_ms:.1f} ms CPU per second ({sent} messages in 3 s, "
          f"{per_msg_us:.0f} us/message = {per_msg_us / bare_us:.1f}x a bare heartbeat_send of {bare_us:.0f} us)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=4, help="world sized for this many drones")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    args = parser.parse_args()
    main(args.agents, args.frames, args.seed, args.width, args.height)
