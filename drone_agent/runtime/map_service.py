"""The global map off the event loop: descriptors in, rebuilt maps and their snapshots out.

Rebuilds run in the agent's map worker process (runtime/map_worker.py), at most one at a time, and
coalesce: everything that arrived during a build goes into the next one. The loop only ever sees
finished, immutable results, and seals each new snapshot the worker returns (the worker holds no key).

The agent searches only the pairs its own origin is in; what it finds goes out as pair hints
(`on_hint`), and every edge of its map comes from verified hints, its own among them.
"""
from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from dataclasses import replace

from drone_agent.mapping import MappingParams, Model
from drone_agent.mapping.hints import PairHint
from drone_agent.runtime.map_worker import (MAP_SCHEME, Cancelled, LandmarkRow, MapResult, MapWorker, Matches, Pair,
                                             Setup, Snapshot)
from protocol import codec, models

log = logging.getLogger(__name__)

__all__ = ["MAP_SCHEME", "MapResult", "MapService", "landmark_row", "mapping_params", "seal_snapshot",
           "snapshot_message", "to_map_hint"]

# The a-contrario bound per pair (expected chance fits as well supported), Bonferroni-corrected for
# the pairs a searcher tests. At 1.0 one 50-drone run accepted a 7-inlier edge that chance explains
# 0.64 times and put an origin 162 degrees off; at 0.1 another accepted a 17-inlier edge at 0.086 and
# turned 12 origins 73 degrees. Rebuilt offline from fifteen 50-drone runs' records
# (tools/eval_run_merge.py), 0.05 against 0.1: no frame off by over 2.6 deg (one run had 77 deg),
# 26 frames off by over 5 deg or 10 m against 36, 742 origins aligned against 743; six 5-, 10- and
# 25-drone runs unchanged (0.01 put a 5-drone origin 1.5 deg off instead of 0.6).
MAX_FALSE_ALARMS = 0.05
# Pairs whose matches pin the heading to 1-1.5 deg (the strip two neighbours share) are weak: kept
# only on a loop of accepted pairs that checks them, or as an origin's only pair (see
# frame_graph.bridges). Rebuilt offline from fifteen runs' records, every
# pair searched by one builder (the runs' own hints had no weak pairs), against refusing them: frames
# off by over 5 deg or 10 m 35 -> 8, origins aligned 589 -> 611 (most in two runs cut short), the
# worst frame's translation lower in 12 runs and 0.1 m higher in one. Accepting them outright instead
# put 20 frames wrong in one cut-short run (9 refused, 3 weak); a weak band up to 2 deg, 13.
WEAK_YAW_SIGMA_DEG = 1.5
# Once the flights end, the drones' hints come over tens of seconds, in bursts as each one finishes its
# search, and a rebuild for a few of them costs as much as for all (the frames are placed and the
# landmarks fused again). A build that only hints wait for starts once none came for HINT_QUIET_S, or
# HINT_WAIT_S after it could have started. Once the agent has landed, so does one that landmarks wait
# for: the others' last landmarks come over the seconds their flights end apart (6-10 s at 50 drones),
# and a search begun on part of them was done again whole. At 50 drones (one run each), post-flight
# worker CPU 69 -> 49 CPU-s, builds that assembled a map 106 -> 54, convergence 44 -> 33 s. Both waits
# are latency: 0.5 s of quiet against 1 s took 25 drones from 12.2 s (two runs) to 8.1-10.1 s (two),
# and at 50 left convergence where it was (33.2 s) with 49 of the 50 agents assembling once (44-47 at 1 s).
HINT_QUIET_S = 0.5
HINT_WAIT_S = 5.0
# Once landed, a map assembled while hints still come is assembled again once they are in: at 50 drones
# 3-6 agents a run did so, and the last of those second assemblies, begun while every other agent
# assembled its first, was what the swarm waited for. So a hint that comes during an assembly (a build
# of hints only) cancels it: the worker stops between two pairs and keeps those it verified. At most
# this many in a row, so that hints that never stop cannot keep the map from being built.
MAX_HINT_CANCELS = 10


def mapping_params(section: object) -> MappingParams:
    """MappingParams from the config's [mapping] section.

    Candidates are every landmark's best match either way (not mutual-best), and a pair whose yaw its
    matches pin down to no better than 1 degree (a shared corner) is refused: on the simulator that
    aligned every origin with no wrong transform (tools/eval_sim_merge.py); up to WEAK_YAW_SIGMA_DEG it
    is weak instead. See MAX_FALSE_ALARMS.
    """
    return MappingParams(
        model=Model.YAW4 if getattr(section, "model") == "4dof" else Model.RIGID6,
        mutual=False,
        max_yaw_sigma_deg=1.0,
        weak_yaw_sigma_deg=WEAK_YAW_SIGMA_DEG,
        max_false_alarms=MAX_FALSE_ALARMS,
        min_correlation=getattr(section, "match_threshold"),
        min_inliers=getattr(section, "min_inliers"),
        iterations=getattr(section, "ransac_iterations"),
        fusion_radius_m=getattr(section, "fusion_radius_m"),
    )


def to_map_hint(hint: models.PairHint) -> PairHint:
    """The mapping layer's view of a pair hint."""
    return PairHint(hint.origin, hint.seq, hint.a, hint.b, hint.matches)


def landmark_row(descriptor: models.LandmarkDescriptor) -> LandmarkRow:
    """The part of a descriptor the map uses, as the plain tuple the worker takes."""
    return (descriptor.origin, descriptor.seq, descriptor.position, descriptor.sigma, descriptor.scheme,
            descriptor.histogram)


def _frame_poses(rows: Snapshot) -> dict[str, models.FramePose]:
    return {origin: models.FramePose(x=x, y=y, z=z, yaw=yaw, rotation=rotation)  # type: ignore[arg-type]
            for origin, (x, y, z, yaw, rotation) in rows.frames.items()}


def seal_snapshot(agent: str, swarm: str, key: bytes, rows: Snapshot) -> bytes:
    """The worker's snapshot rows encoded and signed for the wire; ValueError over the map cap."""
    return codec.encode_map(agent, rows.consensus_origin, rows.map_hash, _frame_poses(rows), rows.landmarks, key,
                            swarm=swarm)


def snapshot_message(agent: str, rows: Snapshot) -> models.GlobalMap:
    """The snapshot rows as the protocol's message (for tools and tests; the agent seals the rows)."""
    fused = tuple(models.FusedLandmark(position=(x, y, z), sigma=sigma,
                                       sources=tuple(models.LandmarkRef(origin=o, seq=q) for o, q in sources))
                  for x, y, z, sigma, sources in rows.landmarks)
    return models.GlobalMap(agent=agent, consensus_origin=rows.consensus_origin, map_hash=rows.map_hash,
                            frames=_frame_poses(rows), landmarks=fused)


class MapService:
    """Feeds the map worker in batches and keeps its latest result for the agent."""

    def __init__(self, agent: str, swarm: str, params: MappingParams, min_interval_s: float, build_share: float,
                 on_result: Callable[[MapResult], None],
                 on_hint: Callable[[Pair, Matches], None] | None = None,
                 hint_quiet_s: float = HINT_QUIET_S, hint_wait_s: float = HINT_WAIT_S) -> None:
        """`on_hint(pair, matches)` is asked to publish what this agent's own search found."""
        self.agent = agent
        self.swarm = swarm
        self.params = params
        self.min_interval_s = min_interval_s
        self.build_share = build_share
        self.latest: MapResult | None = None
        self.builds = 0
        self.build_cpu_s = 0.0  # the worker's CPU over every build
        self.cancelled = 0  # builds cancelled by catch_up()
        self.worker: MapWorker | None = None
        self._pending: list[LandmarkRow] = []
        self._pending_hints: list[PairHint] = []
        self._on_hint = on_hint
        self._hint_quiet_s = hint_quiet_s
        self._hint_wait_s = hint_wait_s
        self._last_hint_at = -float("inf")  # time.monotonic() of the latest hint queued
        self._last_landmark_at = -float("inf")  # and of the latest landmark
        self._landed = False  # catch_up() was called: the camera has ended
        self._coming_back: set[Pair] = set()  # findings of a build that only searched, not back as own hints yet
        self._arrived = asyncio.Event()  # a landmark, or the last of those findings: a settling wait looks again
        self._running = False
        self._assembling = False  # the build under way took hints only
        self._hint_cancels = 0  # builds cancelled for hints since one was finished
        self._on_result = on_result
        self._wanted = asyncio.Event()
        self._sealed: bytes | None = None  # the latest snapshot as served
        self._too_large_logged = False

    def catch_up(self) -> None:
        """Nothing else needs the CPU now (the camera has ended): build at a full share, landmarks once
        they settle (see HINT_QUIET_S), and cancel the build under way if landmarks wait, so that the
        next takes them all in.

        At 50 drones on 2 cores the map worker gets almost no CPU in flight: the build started
        there ends only once the flights do, on a fifth of the landmarks held by then, costing CPU
        every drone's search needs at that moment (~0.18 CPU-s a drone).
        """
        self.build_share = 1.0
        self._landed = True
        if self._pending and self._running and self.worker is not None and self.worker.cancel():
            log.info("map: the build under way is cancelled for the %d landmarks that came during it",
                     len(self._pending))

    @property
    def busy(self) -> bool:
        """True while landmarks or hints wait for a build, or a build is running."""
        return bool(self._pending) or bool(self._pending_hints) or self._wanted.is_set() or self._running

    def add(self, descriptor: models.LandmarkDescriptor) -> None:
        """Queue one held descriptor for the next build (converted in the worker: the loop only routes)."""
        self._pending.append(landmark_row(descriptor))
        self._last_landmark_at = time.monotonic()
        self._arrived.set()
        self._wanted.set()

    def add_hint(self, hint: models.PairHint) -> None:
        """Queue one held pair hint (a peer's or our own) for the next build; once landed, cancel an
        assembly under way for it (see MAX_HINT_CANCELS)."""
        if hint.origin == self.agent and self._coming_back:
            self._coming_back.discard((hint.a, hint.b))
            if not self._coming_back:
                self._arrived.set()
        self._pending_hints.append(to_map_hint(hint))
        self._last_hint_at = time.monotonic()
        self._wanted.set()
        if (self._landed and self._assembling and self._hint_cancels < MAX_HINT_CANCELS
                and self.worker is not None and self.worker.cancel()):
            self._hint_cancels += 1

    async def run(self, stop: asyncio.Event, key: bytes) -> None:
        """Rebuild whenever something new arrived, until `stop`; `key` seals the served snapshots.

        Between builds it waits `min_interval_s`, or longer so that building takes at most
        `build_share` of a core: the map never starves the camera, MAVLink or gossip (the agent
        lifts the share once its camera has ended). The share is of CPU time, not wall time: on a
        crowded machine a build waits for the CPU, and pausing in proportion to that wait slowed
        50 agents' convergence to minutes.
        """
        self.worker = MapWorker(Setup(self.agent, self.params, models.MAX_HINT_MATCHES))
        try:
            await self.worker.start()  # before the flight, while the machine has CPU for its imports
            while not stop.is_set():
                await _wait_either(self._wanted, stop)
                await self._let_input_settle(stop)
                if stop.is_set():
                    return
                self._wanted.clear()
                batch, self._pending = self._pending, []
                hints, self._pending_hints = self._pending_hints, []
                self._running, self._assembling = True, not batch
                try:
                    result = await self.worker.build(batch, hints)
                finally:
                    self._running = self._assembling = False
                self.build_cpu_s += result.build_cpu_s
                if isinstance(result, Cancelled):  # by catch_up() or a hint: its batch is in the worker
                    self.cancelled += 1
                    log.debug("map build cancelled: %d landmarks and %d hints in, %.3f CPU-s", len(batch),
                              len(hints), result.build_cpu_s)
                    self._wanted.set()
                    continue
                self.builds += 1
                self._hint_cancels = 0
                log.debug("map build %d: %d landmarks and %d hints in, %.3f CPU-s over %.1f s, %s", self.builds,
                          len(batch), len(hints), result.build_cpu_s, result.build_s,
                          "searched only" if result.deferred else f"{len(result.aligned)} origins aligned")
                if result.deferred:  # assembled once its findings are back as own hints, or when none came
                    self._last_hint_at = time.monotonic()
                    self._coming_back = set(result.findings) if self._on_hint is not None else set()
                    self._wanted.set()
                else:
                    self.latest = result = self._served(result, key)
                    self._on_result(result)
                if self._on_hint is not None:
                    for pair, found in result.findings.items():
                        self._on_hint(pair, found)
                idle = result.build_cpu_s * (1.0 / self.build_share - 1.0)
                await _sleep_unless(stop, max(self.min_interval_s, idle))
        finally:
            await self.worker.close()
            log.info("map: %d builds (%d cancelled), %.1f CPU-s in the worker", self.builds, self.cancelled,
                     self.build_cpu_s)

    def _served(self, result: MapResult, key: bytes) -> MapResult:
        """The result with its snapshot sealed (a new one if it came with rows, else the one served)."""
        if result.rows is not None:
            try:
                self._sealed = seal_snapshot(self.agent, self.swarm, key, result.rows)
            except ValueError as error:  # over the map cap: the map is still built, only not served
                self._sealed = None
                if not self._too_large_logged:
                    self._too_large_logged = True
                    log.warning("map snapshot not served: %s", error)
        return replace(result, rows=None, snapshot=self._sealed)

    async def _let_input_settle(self, stop: asyncio.Event) -> None:
        """Until what waits for the build has settled, or hint_wait_s is over (see HINT_QUIET_S). In flight
        landmarks wait for nothing; once landed (catch_up), until none came for hint_quiet_s. Hints alone
        wait until none came for hint_quiet_s, and first until the findings of a build that only searched
        are back as own hints."""
        give_up = time.monotonic() + self._hint_wait_s
        while not stop.is_set():
            if self._pending:
                if not self._landed:
                    return
                wake = min(self._last_landmark_at + self._hint_quiet_s, give_up)
            elif self._coming_back:
                self._arrived.clear()
                try:
                    await asyncio.wait_for(_wait_either(self._arrived, stop), max(0.0, give_up - time.monotonic()))
                except TimeoutError:
                    self._coming_back = set()  # not all came (a commit failed): build without them
                    return
                continue
            else:
                wake = min(self._last_hint_at + self._hint_quiet_s, give_up)
            if time.monotonic() >= wake:
                return
            await _sleep_unless(stop, wake - time.monotonic())


async def _wait_either(event: asyncio.Event, stop: asyncio.Event) -> None:
    """Return when `event` or `stop` is set."""
    waiters = [asyncio.ensure_future(event.wait()), asyncio.ensure_future(stop.wait())]
    try:
        await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for waiter in waiters:
            waiter.cancel()


async def _sleep_unless(stop: asyncio.Event, seconds: float) -> None:
    """Sleep `seconds`, or less if `stop` is set meanwhile."""
    try:
        await asyncio.wait_for(stop.wait(), timeout=seconds)
    except TimeoutError:
        pass
