"""Navigation benchmark: what reading MAVLink and estimating poses cost per message, on the SITL log.

Prints, in one run: pymavlink's own parse of the .tlog (the floor any reader pays) and the same log
through MavlinkSource into an asyncio loop (thread + batched hand-off); the two estimators per
message against a loop that only reads the message type; and one ground-point geolocation.
Usage: python tools/bench_navigation.py [--log PATH]
"""
from __future__ import annotations

import argparse
import asyncio
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drone_agent.navigation.autopilot import AutopilotEstimator
from drone_agent.navigation.dead_reckoning import DeadReckoning
from drone_agent.navigation.geolocation import CameraIntrinsics, ground_point
from drone_agent.navigation.pose import Pose
from drone_agent.runtime.mavlink_source import LinkState, MavlinkSource, iter_messages

DEFAULT_LOG = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "mavlink" / "sitl-vtol.tlog"


def per_item_us(action: Callable[[], int]) -> float:
    """Microseconds per item of an action that returns how many items it handled."""
    start = time.perf_counter()
    count = action()
    return (time.perf_counter() - start) / count * 1e6


def source_replay(log: Path) -> tuple[int, int]:
    """(messages, batches) of a fast replay of `log` through MavlinkSource into a running loop."""

    async def run() -> tuple[int, int]:
        received = [0]
        def count(batch: list[Any]) -> None:
            received[0] += len(batch)

        source = MavlinkSource(str(log), asyncio.get_running_loop(), count)
        source.start()
        while not source.finished:
            await asyncio.sleep(0.005)
        await asyncio.sleep(0)
        source.stop()
        if source.state is not LinkState.FINISHED or received[0] != source.stats.messages:
            raise RuntimeError(f"replay incomplete: {received[0]} of {source.stats.messages}, {source.state}")
        return received[0], source.stats.batches

    return asyncio.run(run())


def feed(estimator: Any, messages: list[Any]) -> int:
    """Run every message through an estimator; returns the count."""
    for msg in messages:
        estimator.update(msg)
    return len(messages)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, default=DEFAULT_LOG, help="a .tlog to read (default: the SITL log)")
    args = parser.parse_args()
    messages = list(iter_messages(str(args.log)))
    parse_us = per_item_us(lambda: sum(1 for _ in iter_messages(str(args.log))))
    replay: dict[str, int] = {}

    def batched() -> int:
        replay["messages"], replay["batches"] = source_replay(args.log)
        return replay["messages"]

    source_us = per_item_us(batched)
    type_only_us = per_item_us(lambda: sum(1 for m in messages if m.get_type()))
    autopilot_us = per_item_us(lambda: feed(AutopilotEstimator(), messages))
    dead_reckoning_us = per_item_us(lambda: feed(DeadReckoning(sensor="RAW_IMU[0]"), messages))
    camera, pose = CameraIntrinsics(406.7, 406.7, 320, 180), Pose(0, 0, 0, -120, 0.05, -0.03, 1.2)
    geo_us = per_item_us(lambda: sum(ground_point(pose, (100.0, 60.0), camera) is not None for _ in range(20_000)))
    print(f"log: {args.log.name}, {len(messages)} messages")
    print(f"pymavlink parse of the log (floor)          {parse_us:7.2f} us/msg")
    print(f"MavlinkSource replay into asyncio (batched)   {source_us:7.2f} us/msg  "
          f"= {source_us / parse_us:4.2f}x parse; {replay['batches']} batches, "
          f"{replay['messages'] / replay['batches']:.0f} msg/batch")
    print(f"message loop reading get_type() only          {type_only_us:7.2f} us/msg")
    for name, us in (("AutopilotEstimator.update", autopilot_us), ("DeadReckoning.update", dead_reckoning_us)):
        print(f"{name + ', all messages':45s} {us:7.2f} us/msg  = {us / type_only_us:5.1f}x type-only")
    print(f"ground_point (one pixel)                      {geo_us:7.2f} us/call")


if __name__ == "__main__":
    main()
