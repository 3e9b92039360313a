"""One simulated drone: the real agent, with a rendered camera and a fake autopilot as its hardware.

`python -m tools.swarm_sim.drone RUN_DIR NAME` reads the run file the simulator wrote, rebuilds the
fleet plan (deterministic), and runs `Agent` exactly as on a drone: frames through its camera source,
MAVLink over real UDP. Only the simulator's truth log (the true ground point of each landmark the
agent claims) is written beside it; the agent never sees the truth.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # 50 of these share two cores
os.environ.setdefault("MAVLINK20", "1")

import asyncio  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import IO  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drone_agent.runtime.agent import Agent  # noqa: E402
from drone_agent.runtime.camera_source import CameraSource  # noqa: E402
from drone_agent.runtime.config import AgentConfig  # noqa: E402
from drone_agent.runtime.landmarks import Observation  # noqa: E402
from drone_agent.runtime.logging_setup import configure_logging  # noqa: E402
from protocol.models import LandmarkDescriptor  # noqa: E402
from tools.swarm_sim.autopilot import FakeAutopilot, StreamRates  # noqa: E402
from tools.swarm_sim.camera import SimCamera  # noqa: E402
from tools.swarm_sim.fleet import DronePlan, plan_fleet  # noqa: E402
from tools.swarm_sim.render import Camera  # noqa: E402
from tools.swarm_sim.runfile import RunFile  # noqa: E402

log = logging.getLogger("tools.swarm_sim.drone")


# A live camera: frames come at the scenario's rate whether or not the agent keeps up. Fifty agents on
# two cores lag in bursts (a catch-up, a map build); a few seconds of frames ride those out.
CAMERA_BUFFER_FRAMES = 8
TAKEOFF_POLL_S = 0.2  # how often a drone on the pad looks for the swarm's takeoff
# Fifty drones on one machine hold ~2,300 Zenoh links, and an idle link sends a keep-alive every lease / 4.
# At Zenoh's 10 s lease the idle mesh took 0.22-0.23 cores, once the flights end and the map workers need
# them; at 30 s, 0.07-0.09 (tools/bench_idle_mesh.py). In a 50-drone run Zenoh's threads took 0.07-0.1 cores
# after the last landmark, against 0.2-0.25. On loopback a drone that dies closes its sockets and its peers
# hear at once: the lease only bounds how long a link that falls silent goes unnoticed.
SIM_LINK_LEASE_MS = 30_000


def agent_config(run: RunFile, name: str) -> AgentConfig:
    """The configuration a user would write for this drone."""
    scenario = run.scenario
    camera = Camera.from_hfov(scenario.width, scenario.height, scenario.hfov_deg)
    node = run.nodes[name]
    return AgentConfig.model_validate({
        "agent": {"id": name, "swarm": run.swarm, "key_file": node.key_file,
                  "state_dir": str(run.agent_dir(name) / "state")},
        "camera": {"source": "sim", "fps": scenario.fps, "width": scenario.width, "height": scenario.height,
                   "intrinsics": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy}},
        "mavlink": {"connection": f"udpin:127.0.0.1:{node.mavlink_port}"},
        "zenoh": {"mode": node.zenoh_mode, "listen": node.listen, "connect": node.connect,
                  "multicast_scouting": False, "overrides": {"transport/link/tx/lease": SIM_LINK_LEASE_MS}},
        "logging": {"level": "INFO"},
    })


class TruthLog:
    """Appends, for each own landmark, the world point the drone's camera really saw at its pixel."""

    def __init__(self, plan: DronePlan, camera: Camera, hardware: Hardware, out: IO[str]) -> None:
        self.plan, self.camera, self.hardware, self.out = plan, camera, hardware, out

    def __call__(self, descriptor: LandmarkDescriptor, observation: Observation) -> None:
        north, east = self.plan.true_ground_point(observation.captured_at - self.hardware.boot_time, self.camera,
                                                  observation.pixel)[:2]
        self.out.write(json.dumps({"seq": descriptor.seq, "north": float(north), "east": float(east)}) + "\n")
        self.out.flush()


def landed_after(frames: object, end_time: float) -> object:
    """The camera's frames until the flight's end (on the camera clock): a landed drone films nothing new."""
    for image, t in frames:  # type: ignore[attr-defined]
        if t > end_time:
            return
        yield image, t


class Hardware:
    """The drone's simulated camera and autopilot, powered on at the swarm's takeoff.

    The agent boots first (Zenoh, its state, its map worker) and waits like a drone on the pad: no
    frames, no telemetry. A restarted drone finds the takeoff already released and resumes its flight.
    """

    def __init__(self, run: RunFile, plan: DronePlan, camera: Camera, mavlink_port: int) -> None:
        self.run, self.plan, self.camera, self.mavlink_port = run, plan, camera, mavlink_port
        self.stop = threading.Event()
        self.boot_time = math.inf  # the takeoff, once released
        self.sim_camera: SimCamera | None = None
        self.autopilot: FakeAutopilot | None = None
        self._powered = threading.Event()
        self._thread = threading.Thread(target=self._power_on, name="takeoff", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _power_on(self) -> None:
        while (takeoff := self.run.takeoff_time()) is None:
            if self.stop.wait(TAKEOFF_POLL_S):
                return
        if self.stop.wait(max(0.0, takeoff - time.time())):  # released a moment ahead: the route starts at 0
            return
        scenario, plan = self.run.scenario, self.plan
        rates = StreamRates(heartbeat=1.0, attitude=scenario.telemetry_hz, highres_imu=scenario.telemetry_hz,
                            local_position_ned=scenario.telemetry_hz)
        self.sim_camera = SimCamera(self.run.world, plan.route, self.camera, clock=time.time, boot_time=takeoff,
                                    seed=plan.index)
        self.autopilot = FakeAutopilot(plan.model, f"udpout:127.0.0.1:{self.mavlink_port}", self.stop,
                                       system_id=plan.index % 255 + 1, rates=rates, clock=time.time,
                                       boot_time=takeoff, seed=plan.index, landing=takeoff + scenario.duration_s)
        self.boot_time = takeoff
        self.autopilot.start()
        self._powered.set()

    def frames(self, wanted: Callable[[], bool]) -> Iterator[tuple[np.ndarray, float]]:
        """The camera's frames from takeoff until landing; none if stopped on the pad."""
        while not self._powered.wait(TAKEOFF_POLL_S):
            if self.stop.is_set():
                return
        assert self.sim_camera is not None
        fps = self.run.scenario.fps
        yield from landed_after(self.sim_camera.frames(fps, self.stop, wanted),
                                self.boot_time + self.run.scenario.duration_s)

    def power_off(self) -> None:
        self.stop.set()
        self._thread.join(timeout=5.0)
        if self.autopilot is not None:
            self.autopilot.join(timeout=5.0)
        if self.sim_camera is not None:
            log.info("sim camera skipped %d frames the agent's full buffer could not take", self.sim_camera.skipped)


async def fly(run: RunFile, name: str) -> None:
    """Run the agent until SIGTERM; its simulated hardware from the swarm's takeoff on."""
    scenario = run.scenario
    plan = plan_fleet(scenario.agents, scenario.seed, scenario.duration_s)[run.nodes[name].index]
    camera = Camera.from_hfov(scenario.width, scenario.height, scenario.hfov_deg)
    hardware = Hardware(run, plan, camera, run.nodes[name].mavlink_port)
    source = CameraSource("sim", live=True, fps=scenario.fps, buffer=CAMERA_BUFFER_FRAMES,
                          reader=lambda: hardware.frames(source.has_room))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stop.set)
    with (run.agent_dir(name) / "truth.jsonl").open("a") as truth:
        agent = Agent(agent_config(run, name), camera=source, on_own_landmark=TruthLog(plan, camera, hardware, truth))
        hardware.start()
        run.mark_up(name)
        try:
            await agent.run(stop)
        finally:
            hardware.power_off()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m tools.swarm_sim.drone RUN_DIR NAME", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)
    run = RunFile.load(Path(args[0]))
    configure_logging("INFO")
    asyncio.run(fly(run, args[1]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
