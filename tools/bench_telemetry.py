"""Benchmark one simulated drone's telemetry path: FakeAutopilot -> UDP -> MavlinkSource -> PoseFeed on the loop.

Prints the CPU (% of one core) of the autopilot thread, the MAVLink reader thread and the event loop at
each telemetry rate, and the ratio to a bare baseline measured in the same run at the same rate: a plain
socket thread sending one datagram per tick, a plain thread receiving it and waking the loop once per
datagram, i.e. the floor of any design that wakes each of the three once per tick. Linux (thread CPU clocks).
    PYTHONPATH=. .venv/bin/python tools/bench_telemetry.py --hz 20 10 --seconds 10
"""
from __future__ import annotations

import argparse
import asyncio
import select
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

from drone_agent.navigation.autopilot import AutopilotEstimator
from drone_agent.runtime.mavlink_source import MavlinkSource
from drone_agent.runtime.pose_feed import PoseFeed
from tools.swarm_sim.autopilot import FakeAutopilot, StreamRates
from tools.swarm_sim.fleet import plan_fleet

WARMUP_S = 1.0
TICK_BYTES = 150  # ATTITUDE + HIGHRES_IMU + LOCAL_POSITION_NED as MAVLink 2 packets


@dataclass(frozen=True)
class ThreadLoad:
    """% of one core used by each thread of the path, and the messages per second carried."""

    sender: float
    reader: float
    loop: float
    messages_per_s: float

    @property
    def total(self) -> float:
        return self.sender + self.reader + self.loop


def _cpu_s(thread: threading.Thread) -> float:
    assert thread.ident is not None
    return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


async def _window(sender: threading.Thread, reader: threading.Thread, seconds: float,
                  count: Any) -> ThreadLoad:
    """Thread CPU over `seconds` after a warm-up; `count()` gives messages carried so far."""
    await asyncio.sleep(WARMUP_S)
    start = (_cpu_s(sender), _cpu_s(reader), time.thread_time(), count())
    await asyncio.sleep(seconds)
    end = (_cpu_s(sender), _cpu_s(reader), time.thread_time(), count())
    share = [100.0 * (b - a) / seconds for a, b in zip(start[:3], end[:3], strict=True)]
    return ThreadLoad(share[0], share[1], share[2], (end[3] - start[3]) / seconds)


async def pipeline(hz: float, seconds: float) -> ThreadLoad:
    """The real thing, wired as the agent wires it (a pose notification task per batch that made poses)."""
    loop = asyncio.get_running_loop()
    port = _free_udp_port()
    feed = PoseFeed(AutopilotEstimator())
    poses_changed = asyncio.Condition()

    async def notify() -> None:
        async with poses_changed:
            poses_changed.notify_all()

    def on_batch(messages: list[Any]) -> None:
        if feed.feed(messages):
            loop.create_task(notify())

    source = MavlinkSource(f"udpin:127.0.0.1:{port}", loop, on_batch)
    stop = threading.Event()
    autopilot = FakeAutopilot(plan_fleet(4, 1, 600.0)[0].model, f"udpout:127.0.0.1:{port}", stop,
                              rates=StreamRates(1.0, hz, hz, hz), clock=time.time)
    source.start()
    autopilot.start()
    try:
        return await _window(autopilot.thread, source.thread, seconds, lambda: source.stats.messages)
    finally:
        stop.set()
        autopilot.join(5.0)
        await asyncio.to_thread(source.stop)


async def bare(hz: float, seconds: float) -> ThreadLoad:
    """One datagram per tick through plain sockets and one loop wake-up per datagram: nothing parsed."""
    loop = asyncio.get_running_loop()
    port = _free_udp_port()
    stop = threading.Event()
    received = [0]

    def send() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
            due = time.monotonic()
            while not stop.wait(max(0.0, due - time.monotonic())):
                out.sendto(bytes(TICK_BYTES), ("127.0.0.1", port))
                due += 1.0 / hz

    def receive(sock: socket.socket) -> None:
        while not stop.is_set():
            if select.select([sock], [], [], 0.2)[0]:
                sock.recv(65535)
                received[0] += 3
                loop.call_soon_threadsafe(lambda: None)

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))
        sender, reader = threading.Thread(target=send), threading.Thread(target=receive, args=(sock,))
        reader.start()
        sender.start()
        try:
            return await _window(sender, reader, seconds, lambda: received[0])
        finally:
            stop.set()
            sender.join(5.0)
            reader.join(5.0)


def _row(name: str, load: ThreadLoad, floor: ThreadLoad | None = None) -> str:
    ratio = f"  {load.total / floor.total:4.1f}x the bare floor" if floor is not None and floor.total > 0 else ""
    return (f"  {name:9s} autopilot {load.sender:4.2f}  reader {load.reader:4.2f}  loop {load.loop:4.2f}  "
            f"total {load.total:4.2f} % of a core ({load.messages_per_s:.0f} msg/s){ratio}")


async def main(rates: list[float], seconds: float) -> None:
    for hz in rates:
        floor = await bare(hz, seconds)
        load = await pipeline(hz, seconds)
        print(f"telemetry at {hz:g} Hz:")
        print(_row("bare", floor))
        print(_row("pipeline", load, floor))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hz", type=float, nargs="+", default=[20.0, 10.0], help="telemetry rates to measure")
    parser.add_argument("--seconds", type=float, default=10.0, help="measured window per rate and path")
    args = parser.parse_args()
    asyncio.run(main(args.hz, args.seconds))
