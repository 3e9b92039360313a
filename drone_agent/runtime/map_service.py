"""The global map off the event loop: descriptors in, rebuilt maps and their snapshots out.

Rebuilds run in one worker thread (the builder is not shared between threads), at most one at a
time, and coalesce: everything that arrived during a build goes into the next one. The loop only
ever sees finished, immutable results.

The agent searches only the pairs its own origin is in; what it finds goes out as pair hints
(`on_hint`), and every edge of its map comes from verified hints, its own among them.
"""
from __future__ import annotations

import asyncio
import logging
import math
import os
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from drone_agent.mapping import GlobalMap, GlobalMapBuilder, MapLandmark, MappingParams, Model
from drone_agent.mapping.hints import PairHint
from protocol import models

log = logging.getLogger(__name__)

MAP_SCHEME = "hsv888"
MAP_THREAD_NICE = 10
Pair = tuple[str, str]
Matches = tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class MapResult:
    """One finished build: the map, its snapshot for the wire, and what the build cost."""

    map: GlobalMap
    snapshot: models.GlobalMap
    landmarks: int
    build_s: float
    build_cpu_s: float  # the map thread's own CPU time: what the build really took from the machine
    findings: dict[Pair, Matches]


def mapping_params(section: object) -> MappingParams:
    """MappingParams from the config's [mapping] section.

    Candidates are every landmark's best match either way (not mutual-best), and a pair whose yaw its
    matches pin down to no better than 1 degree (a shared corner) is refused: on the simulator that
    aligned every origin with no wrong transform (tools/eval_sim_merge.py).
    """
    return MappingParams(
        model=Model.YAW4 if getattr(section, "model") == "4dof" else Model.RIGID6,
        mutual=False,
        max_yaw_sigma_deg=1.0,
        min_correlation=getattr(section, "match_threshold"),
        min_inliers=getattr(section, "min_inliers"),
        iterations=getattr(section, "ransac_iterations"),
        fusion_radius_m=getattr(section, "fusion_radius_m"),
    )


def to_map_landmark(descriptor: models.LandmarkDescriptor) -> MapLandmark | None:
    """The mapping layer's view of a descriptor; None for histogram schemes the map cannot compare."""
    if descriptor.scheme != MAP_SCHEME:
        return None
    return MapLandmark(
        descriptor.origin,
        descriptor.seq,
        np.array(descriptor.position, dtype=np.float64),
        np.frombuffer(descriptor.histogram, dtype=np.uint8),
    )


def to_map_hint(hint: models.PairHint) -> PairHint:
    """The mapping layer's view of a pair hint."""
    return PairHint(hint.origin, hint.seq, hint.a, hint.b, hint.matches)


def worth_publishing(previous: Matches | None, found: Matches) -> bool:
    """A finding goes out when it is the pair's first, or has a quarter more inliers than the last sent.

    Peers refit a hint over their own candidates, so an older hint of the same alignment already
    brings in the newer inliers: a hint per rebuild would cost bytes and tell nothing new.
    """
    if len(found) < 2:
        return False
    return previous is None or len(found) >= max(len(previous) + 2, 1.25 * len(previous))


def snapshot(agent: str, built: GlobalMap, sigmas: dict[tuple[str, int], float],
             full_rotation: bool) -> models.GlobalMap:
    """The part of the map in `agent`'s connected component, in its consensus frame.

    A fused landmark's sigma is its sources' smallest sigma over sqrt(n): averaging n independent
    sightings. The full rotation is sent only for the 6-DoF model; yaw says it all otherwise.
    """
    own = built.frames.get(agent)
    root = own.root if own is not None else agent
    frames = {}
    for origin, frame in sorted(built.frames.items()):
        if frame.root != root:
            continue
        transform = frame.root_from_origin
        x, y, z = (float(v) for v in transform.translation)
        rotation = tuple(float(v) for v in transform.rotation.reshape(-1)) if full_rotation else None
        frames[origin] = models.FramePose(x=x, y=y, z=z, yaw=math.remainder(transform.yaw, math.tau),
                                          rotation=rotation)  # type: ignore[arg-type]
    fused = tuple(
        models.FusedLandmark(
            position=tuple(float(v) for v in lm.position),  # type: ignore[arg-type]
            sigma=min(sigmas.get(source, 0.0) for source in lm.sources) / math.sqrt(len(lm.sources)),
            sources=tuple(models.LandmarkRef(origin=o, seq=s) for o, s in lm.sources),
        )
        for lm in built.landmarks
        if lm.frame == root
    )
    return models.GlobalMap(agent=agent, consensus_origin=root, map_hash=built.digest, frames=frames,
                            landmarks=fused)


class MapService:
    """Owns the GlobalMapBuilder; feeds it in batches and rebuilds in a worker thread."""

    def __init__(self, agent: str, params: MappingParams, min_interval_s: float, build_share: float,
                 on_result: Callable[[MapResult], None],
                 on_hint: Callable[[Pair, Matches], None] | None = None) -> None:
        """`on_hint(pair, matches)` is asked to publish what this agent's own search found."""
        self.agent = agent
        self.min_interval_s = min_interval_s
        self.build_share = build_share
        self.skipped: Counter[str] = Counter()
        self.latest: MapResult | None = None
        self.builds = 0
        self._builder = GlobalMapBuilder(params, searcher=agent)
        self._full_rotation = params.model is Model.RIGID6
        self._pending: list[models.LandmarkDescriptor] = []
        self._pending_hints: list[PairHint] = []
        self._published: dict[Pair, Matches] = {}
        self._on_hint = on_hint
        self._sigmas: dict[tuple[str, int], float] = {}  # worker thread only
        self._held = 0
        self._running = False
        self._on_result = on_result
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="map", initializer=_lower_priority)
        self._wanted = asyncio.Event()

    @property
    def busy(self) -> bool:
        """True while landmarks or hints wait for a build, or a build is running."""
        return bool(self._pending) or bool(self._pending_hints) or self._wanted.is_set() or self._running

    def add(self, descriptor: models.LandmarkDescriptor) -> None:
        """Queue one held descriptor for the next build (converted there: the loop only routes)."""
        self._pending.append(descriptor)
        self._wanted.set()

    def add_hint(self, hint: models.PairHint) -> None:
        """Queue one held pair hint for the next build; an own hint also marks its finding as published."""
        if hint.origin == self.agent:
            self._published[(hint.a, hint.b)] = hint.matches
        self._pending_hints.append(to_map_hint(hint))
        self._wanted.set()

    async def run(self, stop: asyncio.Event) -> None:
        """Rebuild whenever something new arrived, until `stop`.

        Between builds it waits `min_interval_s`, or longer so that building takes at most
        `build_share` of a core: the map never starves the camera, MAVLink or gossip. The share is
        of CPU time, not wall time: on a crowded machine a build waits for the CPU, and pausing in
        proportion to that wait slowed 50 agents' convergence to minutes.
        """
        loop = asyncio.get_running_loop()
        try:
            while not stop.is_set():
                await _wait_either(self._wanted, stop)
                if stop.is_set():
                    return
                self._wanted.clear()
                batch, self._pending = self._pending, []
                hints, self._pending_hints = self._pending_hints, []
                self._running = True
                try:
                    result = await loop.run_in_executor(self._executor, self._build, batch, hints)
                finally:
                    self._running = False
                self.latest = result
                self.builds += 1
                self._on_result(result)
                self._publish_findings(result.findings)
                idle = result.build_cpu_s * (1.0 / self.build_share - 1.0)
                await _sleep_unless(stop, max(self.min_interval_s, idle))
        finally:
            self._executor.shutdown(wait=True, cancel_futures=True)

    def _publish_findings(self, findings: dict[Pair, Matches]) -> None:
        for pair, found in findings.items():
            if self._on_hint is not None and worth_publishing(self._published.get(pair), found):
                self._published[pair] = found
                self._on_hint(pair, found)

    def _build(self, batch: list[models.LandmarkDescriptor], hints: list[PairHint]) -> MapResult:
        started, started_cpu = time.perf_counter(), time.thread_time()
        landmarks = []
        for descriptor in batch:
            landmark = to_map_landmark(descriptor)  # always converts: the protocol bounds are tighter
            if landmark is None:
                self.skipped["unsupported_scheme"] += 1
                continue
            self._sigmas[landmark.key] = descriptor.sigma
            landmarks.append(landmark)
        self._held += self._builder.add(landmarks)
        self._builder.add_hints(hints)
        built = self._builder.build()
        wire = snapshot(self.agent, built, self._sigmas, self._full_rotation)
        findings = self._builder.findings(models.MAX_HINT_MATCHES)
        return MapResult(built, wire, self._held, time.perf_counter() - started, time.thread_time() - started_cpu,
                         findings)


async def _wait_either(event: asyncio.Event, stop: asyncio.Event) -> None:
    """Return when `event` or `stop` is set."""
    waiters = [asyncio.ensure_future(event.wait()), asyncio.ensure_future(stop.wait())]
    try:
        await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for waiter in waiters:
            waiter.cancel()


def _lower_priority() -> None:
    """The map thread yields the CPU to the sources and the network (Linux: a thread's own nice value)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), MAP_THREAD_NICE)
    except (OSError, AttributeError):  # not permitted or not Linux: build at normal priority
        pass


async def _sleep_unless(stop: asyncio.Event, seconds: float) -> None:
    """Sleep `seconds`, or less if `stop` is set meanwhile."""
    try:
        await asyncio.wait_for(stop.wait(), timeout=seconds)
    except TimeoutError:
        pass
