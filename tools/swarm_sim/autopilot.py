"""A fake flight controller: real MAVLink 2 over UDP, in the drone's own start frame, with noise and drift.

`TelemetryModel` is the pure part (message field values for time t, noise drawn from a passed-in
generator), `tick_schedule` the pure send schedule; `FakeAutopilot` is the thin thread that owns the
pymavlink link. The messages due at one instant leave in one UDP datagram, as autopilots and routers
batch them, and a second of ticks is built in one go: 50 autopilots share two cores with their agents,
and a thread woken from sleep runs its Python several times slower than a warm one.
"""
from __future__ import annotations

import math
import os
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from drone_agent.navigation.rotation import wrap_angle
from tools.swarm_sim.frames import StartFrame
from tools.swarm_sim.routes import Route, TruePose

os.environ["MAVLINK20"] = "1"  # must precede the first pymavlink import in the process
from pymavlink import mavutil  # noqa: E402

# HIGHRES_IMU fields_updated: accel xyz, gyro xyz, abs pressure, pressure altitude, temperature (no magnetometer:
# it would give away true north, which the agent must not see).
IMU_FIELDS_UPDATED = 0b0111 | (0b0111 << 3) | (1 << 9) | (1 << 11) | (1 << 12)
SEA_LEVEL_HPA = 1013.25


@dataclass(frozen=True)
class AutopilotNoise:
    """Sensor noise (1-sigma per sample), per-drone biases (1-sigma of the draw) and position drift."""

    accel_noise: float = 0.05
    accel_bias: float = 0.03
    gyro_noise: float = 0.002
    gyro_bias: float = 0.001
    attitude_noise: float = 0.001
    position_noise: float = 0.02
    velocity_noise: float = 0.03
    drift_per_sqrt_s: float = 0.03
    vertical_drift_per_sqrt_s: float = 0.01


@dataclass(frozen=True)
class StreamRates:
    """Messages per second for each stream."""

    heartbeat: float = 1.0
    attitude: float = 20.0
    highres_imu: float = 20.0
    local_position_ned: float = 20.0

    def as_dict(self) -> dict[str, float]:
        return {"HEARTBEAT": self.heartbeat, "ATTITUDE": self.attitude, "HIGHRES_IMU": self.highres_imu,
                "LOCAL_POSITION_NED": self.local_position_ned}


GROUND_RATES = StreamRates(heartbeat=1.0, attitude=1.0, highres_imu=1.0, local_position_ned=1.0)  # landed


@dataclass(frozen=True, eq=False)
class DriftWalk:
    """A seeded random walk of the position estimate, sampled every step_s and interpolated: pure in t."""

    step_s: float
    offsets: np.ndarray

    @classmethod
    def create(cls, rng: np.random.Generator, noise: AutopilotNoise, horizon_s: float,
               step_s: float = 1.0) -> DriftWalk:
        steps = max(2, math.ceil(horizon_s / step_s) + 1)
        sigma = np.array([noise.drift_per_sqrt_s] * 2 + [noise.vertical_drift_per_sqrt_s]) * math.sqrt(step_s)
        increments = rng.normal(0.0, 1.0, size=(steps - 1, 3)) * sigma
        return cls(step_s, np.vstack([np.zeros(3), np.cumsum(increments, axis=0)]))

    def __post_init__(self) -> None:
        object.__setattr__(self, "_rows", [tuple(float(v) for v in row) for row in self.offsets])

    def at(self, t: float) -> tuple[float, float, float]:
        """Drift (north, east, down) at time t, linearly interpolated; zero before boot, held after the horizon."""
        rows = self._rows
        position = max(0.0, t / self.step_s)
        index = int(position)
        if index >= len(rows) - 1:
            return rows[-1]
        frac = position - index
        (a0, a1, a2), (b0, b1, b2) = rows[index], rows[index + 1]
        return (a0 + (b0 - a0) * frac, a1 + (b1 - a1) * frac, a2 + (b2 - a2) * frac)

    def max_abs_between(self, t0: float, t1: float) -> float:
        """Largest horizontal drift magnitude over [t0, t1] (interpolation never exceeds the samples)."""
        lo = min(len(self.offsets) - 1, max(0, int(math.floor(t0 / self.step_s))))
        hi = max(lo + 1, min(len(self.offsets), int(math.ceil(t1 / self.step_s)) + 1))
        return float(np.max(np.linalg.norm(self.offsets[lo:hi, :2], axis=1)))


def start_frame_for(route: Route, rng: np.random.Generator) -> StartFrame:
    """The drone's own frame: origin on the ground under where it starts, x axis at a random yaw."""
    start = route.pose_at(0.0).position
    return StartFrame(float(start[0]), float(start[1]), float(rng.uniform(-math.pi, math.pi)))


@dataclass(frozen=True, eq=False)
class TelemetryModel:
    """Everything an autopilot reports at time t (seconds since boot = the route's clock), in the start frame."""

    route: Route
    start: StartFrame
    noise: AutopilotNoise
    accel_bias: np.ndarray
    gyro_bias: np.ndarray
    drift: DriftWalk

    @classmethod
    def create(cls, route: Route, start: StartFrame, noise: AutopilotNoise, rng: np.random.Generator,
               horizon_s: float) -> TelemetryModel:
        """Draw this drone's biases and drift walk once."""
        return cls(route, start, noise, rng.normal(0.0, noise.accel_bias, 3), rng.normal(0.0, noise.gyro_bias, 3),
                   DriftWalk.create(rng, noise, horizon_s))

    # The three message builders work on plain floats: 50 autopilots share two cores with their agents.
    def attitude(self, pose: TruePose, rng: np.random.Generator) -> dict[str, Any]:
        """ATTITUDE fields: local yaw = world yaw - start yaw; roll, pitch and body rates are frame-free."""
        n = rng.standard_normal(6).tolist()
        sa, sg = self.noise.attitude_noise, self.noise.gyro_noise
        p, q, r = pose.body_rates.tolist()
        return {"time_boot_ms": _boot_ms(pose.t), "roll": pose.roll + sa * n[0], "pitch": pose.pitch + sa * n[1],
                "yaw": wrap_angle(pose.yaw - self.start.yaw_rad + sa * n[2]), "rollspeed": p + sg * n[3],
                "pitchspeed": q + sg * n[4], "yawspeed": r + sg * n[5]}

    def highres_imu(self, pose: TruePose, rng: np.random.Generator) -> dict[str, Any]:
        """HIGHRES_IMU fields: body specific force and rates with bias and noise, baro altitude with drift."""
        n = rng.standard_normal(6).tolist()
        sa, sg = self.noise.accel_noise, self.noise.gyro_noise
        fx, fy, fz = pose.specific_force_body.tolist()
        bx, by, bz = self.accel_bias.tolist()
        p, q, r = pose.body_rates.tolist()
        gx, gy, gz = self.gyro_bias.tolist()
        altitude = -float(pose.position[2]) - self.drift.at(pose.t)[2]
        return {"time_usec": int(round(pose.t * 1e6)), "xacc": fx + bx + sa * n[0], "yacc": fy + by + sa * n[1],
                "zacc": fz + bz + sa * n[2], "xgyro": p + gx + sg * n[3], "ygyro": q + gy + sg * n[4],
                "zgyro": r + gz + sg * n[5], "xmag": 0.0, "ymag": 0.0, "zmag": 0.0,
                "abs_pressure": SEA_LEVEL_HPA * (1 - 2.25577e-5 * altitude) ** 5.25588,
                "diff_pressure": 0.0, "pressure_alt": altitude, "temperature": 20.0,
                "fields_updated": IMU_FIELDS_UPDATED}

    def local_position_ned(self, pose: TruePose, rng: np.random.Generator) -> dict[str, Any]:
        """LOCAL_POSITION_NED fields: the true position in the start frame (R(yaw)^T (p - origin)), drift, noise."""
        n = rng.standard_normal(6).tolist()
        sp, sv = self.noise.position_noise, self.noise.velocity_noise
        c, s = math.cos(self.start.yaw_rad), math.sin(self.start.yaw_rad)
        pn, pe, pd = pose.position.tolist()
        vn, ve, vd = pose.velocity.tolist()
        dn, de = pn - self.start.north_m, pe - self.start.east_m
        drift_n, drift_e, drift_d = self.drift.at(pose.t)
        return {"time_boot_ms": _boot_ms(pose.t), "x": c * dn + s * de + drift_n + sp * n[0],
                "y": -s * dn + c * de + drift_e + sp * n[1], "z": pd + drift_d + sp * n[2],
                "vx": c * vn + s * ve + sv * n[3], "vy": -s * vn + c * ve + sv * n[4], "vz": vd + sv * n[5]}

    @staticmethod
    def heartbeat() -> dict[str, Any]:
        """A flying, armed generic quadrotor."""
        return {"type": mavutil.mavlink.MAV_TYPE_QUADROTOR, "autopilot": mavutil.mavlink.MAV_AUTOPILOT_GENERIC,
                "base_mode": mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                | mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                "custom_mode": 0, "system_status": mavutil.mavlink.MAV_STATE_ACTIVE}


def _boot_ms(t: float) -> int:
    """MAVLink's uint32 milliseconds since boot (never negative)."""
    return max(0, int(t * 1000.0)) % (1 << 32)


class FakeAutopilot:
    """Streams a TelemetryModel as MAVLink 2 to `address` (e.g. udpout:127.0.0.1:14550) until `stop` is set.

    Route time t = clock() - boot_time (default: the clock when the thread starts), so a camera on the same
    clock and boot_time renders the same instant; time_boot_ms is t in milliseconds. A tick's messages
    describe its due instant and share one datagram; a tick found more than one period late is dropped
    (counted in `skipped`), so a stalled autopilot never bursts stale samples. From `landing` (a clock
    time) on it streams at `ground_rates`: a landed drone's agent needs no 10 Hz poses, and 50 of them
    streaming on a laptop took a third of a core from the map builds that follow the flights.
    """

    def __init__(self, model: TelemetryModel, address: str, stop: threading.Event, system_id: int = 1,
                 rates: StreamRates | None = None, clock: Callable[[], float] = time.monotonic,
                 boot_time: float | None = None, seed: int = 0, landing: float = math.inf,
                 ground_rates: StreamRates = GROUND_RATES) -> None:
        if not 1 <= system_id <= 255:
            raise ValueError(f"system_id must be 1..255, got {system_id}")
        self.rates = rates or StreamRates()
        self.ground_rates = ground_rates
        for stream_rates in (self.rates, ground_rates):
            if any(not (0 < rate <= 1000) for rate in stream_rates.as_dict().values()):
                raise ValueError(f"stream rates must be in (0, 1000] Hz, got {stream_rates}")
        self.landing = landing
        self.model, self.address, self.stop, self.system_id = model, address, stop, system_id
        self.clock, self.boot_time, self.seed = clock, boot_time, seed
        self.sent: Counter[str] = Counter()
        self.skipped: Counter[str] = Counter()  # messages not sent because the thread fell a tick behind
        self.thread = threading.Thread(target=self.run, name=f"fake-autopilot-{system_id}", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def join(self, timeout: float | None = None) -> None:
        self.thread.join(timeout)

    def run(self) -> None:
        link = mavutil.mavlink_connection(self.address, source_system=self.system_id, source_component=1)
        try:
            self._stream(link)
        finally:
            link.close()

    def _stream(self, link: Any) -> None:
        rng = np.random.default_rng(self.seed)
        boot = self.clock() if self.boot_time is None else self.boot_time
        packets = _PacketSink()
        mav = mavutil.mavlink.MAVLink(packets, srcSystem=self.system_id, srcComponent=1)
        senders: dict[str, Callable[[TruePose], None]] = {
            "HEARTBEAT": lambda pose: mav.heartbeat_send(**self.model.heartbeat()),
            "ATTITUDE": lambda pose: mav.attitude_send(**self.model.attitude(pose, rng)),
            "HIGHRES_IMU": lambda pose: mav.highres_imu_send(**self.model.highres_imu(pose, rng)),
            "LOCAL_POSITION_NED": lambda pose: mav.local_position_ned_send(**self.model.local_position_ned(pose, rng)),
        }
        rates, first = self.rates, self.clock()
        schedule = tick_schedule(rates)
        while not self.stop.is_set():
            if rates is self.rates and self.clock() >= self.landing:
                rates, first = self.ground_rates, self.clock()
                schedule = tick_schedule(rates)
            periods = {name: 1.0 / rate for name, rate in rates.as_dict().items()}
            ticks = []  # (due on the clock, streams, one datagram), PREPARE_S of them at a time
            for offset, names in _until(schedule, PREPARE_S):
                due = first + offset
                pose = self.model.route.pose_at(due - boot)  # one true pose per tick, shared by its messages
                for name in names:
                    senders[name](pose)
                ticks.append((due, names, packets.take()))
            for due, names, datagram in ticks:
                wait = due - self.clock()
                if wait > 0:
                    _pause(self.stop, wait)
                if self.stop.is_set():
                    return
                if -wait > min(periods[name] for name in names):
                    self.skipped.update(names)  # a stalled thread drops stale ticks rather than burst them
                    continue
                link.write(datagram)
                self.sent.update(names)


PREPARE_S = 1.0  # seconds of ticks built per batch
SLEEP_MAX_S = 0.25  # longer pauses wait on the stop event, shorter ones sleep: ~50 us less CPU per wake-up


def _pause(stop: threading.Event, seconds: float) -> None:
    """Wait `seconds`; a stop request ends a long wait at once and a short one at its end."""
    if seconds > SLEEP_MAX_S:
        stop.wait(seconds)
    else:
        time.sleep(seconds)


class _PacketSink:
    """Where pymavlink's MAVLink.send writes: collects one tick's packets for a single datagram."""

    def __init__(self) -> None:
        self._parts: list[bytes] = []

    def write(self, data: bytes | bytearray) -> None:
        self._parts.append(bytes(data))

    def take(self) -> bytes:
        data = b"".join(self._parts)
        self._parts.clear()
        return data


def tick_schedule(rates: StreamRates) -> Iterator[tuple[float, tuple[str, ...]]]:
    """(seconds after the first tick, streams due) forever, in time order; each stream keeps its exact rate.

    Streams due in the same microsecond share a tick, in `StreamRates.as_dict` order (ATTITUDE before the
    position it orients).
    """
    periods_us = {name: 1e6 / rate for name, rate in rates.as_dict().items()}
    counts = dict.fromkeys(periods_us, 0)
    while True:
        due = {name: round(counts[name] * period) for name, period in periods_us.items()}
        now_us = min(due.values())
        names = tuple(name for name in periods_us if due[name] == now_us)
        for name in names:
            counts[name] += 1
        yield now_us / 1e6, names


def _until(schedule: Iterator[tuple[float, tuple[str, ...]]], span_s: float) -> Iterator[tuple[float, tuple[str, ...]]]:
    """The schedule's next ticks covering `span_s` seconds from the first of them (at least one tick)."""
    offset, names = next(schedule)
    end = offset + span_s
    yield offset, names
    while True:
        offset, names = next(schedule)
        yield offset, names
        if offset >= end:
            return
