"""Poses re-stamped on the host clock, from a real .tlog and from hand-built MAVLink messages."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from drone_agent.navigation.autopilot import AutopilotEstimator  # noqa: E402
from drone_agent.navigation.pose import PoseOutOfRange  # noqa: E402
from drone_agent.runtime.mavlink_source import iter_messages  # noqa: E402
from drone_agent.runtime.pose_feed import ClockOffset, PoseFeed  # noqa: E402


def stamped(msg: object, host_time: float) -> object:
    msg._timestamp = host_time  # type: ignore[attr-defined]
    return msg


def test_clock_offset_is_the_minimum_latency_and_resets_on_reboot() -> None:
    clock = ClockOffset()
    for i, latency in enumerate([0.030, 0.002, 0.050, 0.010]):
        clock.observe(10.0 + i, 1000.0 + 10.0 + i + latency)
    assert clock.value == pytest.approx(1000.002)
    clock.observe(0.5, 2000.0)  # the autopilot rebooted: its clock went back
    assert clock.resets == 1 and clock.value == pytest.approx(1999.5)


def test_poses_are_stamped_on_the_host_clock_and_held_briefly_at_the_end() -> None:
    feed = PoseFeed(AutopilotEstimator())
    batch = []
    for i in range(10):
        boot_ms = 1000 + 100 * i
        host = 5000.0 + boot_ms / 1000.0 + 0.004
        batch.append(stamped(mavlink.MAVLink_attitude_message(boot_ms, 0.0, 0.0, 0.1, 0, 0, 0), host))
        batch.append(stamped(mavlink.MAVLink_local_position_ned_message(boot_ms, i * 1.0, 0.0, -50.0, 10, 0, 0), host))
    assert feed.feed(batch) >= 9
    pose = feed.at(5001.454)
    assert pose.north == pytest.approx(4.5, abs=1e-6)
    assert feed.at(5001.904 + 0.1).north == pytest.approx(9.0)
    with pytest.raises(PoseOutOfRange):
        feed.at(5001.904 + 1.0)


def test_a_real_sitl_log_gives_poses_in_its_own_recorded_time(mavlink_dir: Path) -> None:
    log = mavlink_dir / "sitl-vtol.tlog"
    feed = PoseFeed(AutopilotEstimator())
    messages = list(iter_messages(str(log)))
    feed.feed(messages)
    span = feed.span()
    assert span is not None and len(feed.history) > 100
    recorded = [m._timestamp for m in messages]
    assert min(recorded) - 1.0 <= span[0] and span[1] <= max(recorded) + 1.0
    print(f"poses {len(feed.history)}, span {span[1] - span[0]:.1f} s, clock resets {feed.clock.resets}")


def test_a_backlog_read_late_is_placed_by_the_best_offset_known_at_lookup() -> None:
    """At start-up the first messages may sit in the socket for seconds: stamping them on arrival would
    shift those poses by the backlog; kept on the autopilot clock they land where they belong."""
    feed = PoseFeed(AutopilotEstimator())
    backlog = []
    for i in range(10):  # sent 0.1 s apart, all read at once 5 s late
        boot_ms = 1000 + 100 * i
        backlog.append(stamped(mavlink.MAVLink_attitude_message(boot_ms, 0.0, 0.0, 0.0, 0, 0, 0), 5006.0))
        backlog.append(stamped(mavlink.MAVLink_local_position_ned_message(boot_ms, i * 10.0, 0, -50, 0, 0, 0), 5006.0))
    feed.feed(backlog)
    prompt = [stamped(mavlink.MAVLink_attitude_message(2000, 0.0, 0.0, 0.0, 0, 0, 0), 5002.001),
              stamped(mavlink.MAVLink_local_position_ned_message(2000, 100.0, 0, -50, 0, 0, 0), 5002.001)]
    feed.feed(prompt)
    assert feed.clock.value == pytest.approx(5000.001)
    assert feed.at(5001.451).north == pytest.approx(45.0, abs=1e-6)  # boot 1.45 s: between samples 4 and 5
    span = feed.span()
    assert span is not None and span[0] == pytest.approx(5001.001) and span[1] == pytest.approx(5002.001)
