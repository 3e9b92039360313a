"""Record one simulated drone's flight as a real drone's logs would be: a folder of frames and a .tlog.

The frames are named by capture time (like ../shared/data/phantom3-village/frames) and the .tlog
holds real MAVLink 2 records (8-byte big-endian microseconds + the message bytes), so a recording
replays through the agent's ordinary camera and MAVLink sources.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

os.environ["MAVLINK20"] = "1"  # must precede the first pymavlink import in the process
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from tools.swarm_sim.autopilot import StreamRates  # noqa: E402
from tools.swarm_sim.camera import SimCamera  # noqa: E402
from tools.swarm_sim.fleet import DronePlan  # noqa: E402

# Recordings are stamped on a Unix-like clock, as a real companion computer would stamp them.
DEFAULT_EPOCH_S = 1_700_000_000.0


@dataclass(frozen=True)
class Recording:
    """Where one drone's recording lives."""

    frames: Path
    tlog: Path
    frame_count: int
    message_count: int


def record_flight(plan: DronePlan, world_path: Path, out: Path, duration_s: float, fps: float,
                  rates: StreamRates | None = None, epoch_s: float = DEFAULT_EPOCH_S,
                  jpeg_quality: int = 90) -> Recording:
    """Render `duration_s` of `plan`'s flight at `fps` into out/frames and its telemetry into out/flight.tlog."""
    if duration_s <= 0 or fps <= 0:
        raise ValueError(f"duration_s and fps must be > 0, got {duration_s}, {fps}")
    frames_dir = out / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    camera = SimCamera(world_path, plan.route, seed=plan.index)
    frame_times = np.arange(0.0, duration_s, 1.0 / fps)
    for t in frame_times:
        image = camera.frame_at(float(t))
        cv2.imwrite(str(frames_dir / f"{epoch_s + t:.6f}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    tlog = out / "flight.tlog"
    messages = write_tlog(plan, tlog, duration_s, rates or StreamRates(), epoch_s)
    return Recording(frames_dir, tlog, len(frame_times), messages)


def write_tlog(plan: DronePlan, path: Path, duration_s: float, rates: StreamRates, epoch_s: float) -> int:
    """The autopilot's stream for [0, duration_s) as .tlog records; the number of messages written."""
    mav = mavlink.MAVLink(None, srcSystem=plan.index % 255 + 1, srcComponent=1)
    rng = np.random.default_rng([plan.index, 7])
    model = plan.model
    builders = {
        "HEARTBEAT": lambda pose: mav.heartbeat_encode(**model.heartbeat()),
        "ATTITUDE": lambda pose: mav.attitude_encode(**model.attitude(pose, rng)),
        "HIGHRES_IMU": lambda pose: mav.highres_imu_encode(**model.highres_imu(pose, rng)),
        "LOCAL_POSITION_NED": lambda pose: mav.local_position_ned_encode(**model.local_position_ned(pose, rng)),
    }
    schedule = sorted(
        (float(t), name)
        for name, rate in rates.as_dict().items()
        for t in np.arange(0.0, duration_s, 1.0 / rate)
    )
    with path.open("wb") as out:
        for t, name in schedule:
            message = builders[name](model.route.pose_at(t))
            out.write(struct.pack(">Q", int(round((epoch_s + t) * 1e6))) + message.pack(mav))
    return len(schedule)
