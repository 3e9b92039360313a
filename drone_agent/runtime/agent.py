"""The drone agent: one asyncio loop wiring the sources, the landmark pipeline, state, gossip and the map.

Data flow: camera frames + MAVLink poses -> LandmarkPipeline -> StateStore (committed first) ->
GossipDriver (published) -> MapService. Peers' landmarks come back through the ZenohLink, are
verified by the protocol codec, held by the gossip core, written to state in batches and mapped.
What the map's own search finds goes out the same way, as pair hints in the agent's record stream.
Blocking work (SQLite commits, map rebuilds) runs off the loop; the loop only routes.
"""
from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import random
import time
from collections import Counter, deque
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from drone_agent.gossip import GossipConfig, GossipCore, TrickleParams
from drone_agent.navigation.autopilot import AutopilotEstimator
from drone_agent.navigation.dead_reckoning import DeadReckoning
from drone_agent.navigation.geolocation import CameraIntrinsics
from drone_agent.navigation.pose import PoseEstimator
from drone_agent.perception.detector import LandmarkCandidate
from drone_agent.perception.frames import Grid
from drone_agent.runtime.camera_source import CameraHealth, CameraSource, Frame
from drone_agent.runtime.config import AgentConfig
from drone_agent.runtime.gossip_driver import GossipDriver
from drone_agent.runtime.heap import trim_heap_forever
from drone_agent.runtime.landmarks import LandmarkPipeline, Observation
from drone_agent.runtime.map_service import MAP_SCHEME, MapResult, MapService, mapping_params
from drone_agent.runtime.mavlink_source import LinkState, MavlinkSource
from drone_agent.runtime.own_records import OwnRecordCommits
from drone_agent.runtime.pose_feed import PoseFeed
from drone_agent.runtime.sdnotify import Notifier, keep_watchdog
from drone_agent.runtime.state import HeldLandmark, StateStore
from drone_agent.runtime.zenoh_config import config_from_inserts
from drone_agent.runtime.zenoh_link import QUERY_END_MARGIN_S, IncomingQuery, Received, ZenohLink
from protocol import codec, models
from protocol.auth import load_swarm_key
from protocol.errors import ProtocolError
from protocol.keys import KeyKind, ParsedKey, image_key, map_key, parse_key, status_key

log = logging.getLogger(__name__)
T = TypeVar("T")

PEER_FLUSH_S = 0.25
REPLAY_POSE_WAIT_S = 30.0
LIVE_POSE_WAIT_S = 0.5
# Own landmarks committing at once; then the frame loop waits. Each holds its frame until committed
# (the landmarks of one frame share it): 16 is at most ~15 MB at 640x480. At 8, the bursts of a
# frame that ends several drops kept 50 crowded drones' frame loops waiting half of every flight.
MAX_OWN_COMMITS = 16
MAX_FRAMES_IN_DETECTION = 4  # frames handed to the perception thread and not yet placed


class FrameSource(Protocol):
    """What the agent needs of a camera: CameraSource, or a simulator's camera behind the same face."""

    live: bool
    health: CameraHealth

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def frames(self) -> AsyncIterator[Frame]: ...


def make_estimator(kind: str) -> PoseEstimator:
    """The pose estimator the configuration names: the autopilot's own, or IMU dead reckoning."""
    return AutopilotEstimator() if kind == "autopilot" else DeadReckoning()


def wants_json(parameters: str) -> bool:
    """True when a query asks for JSON (`?format=json`), for clients without our decoder."""
    return "format=json" in parameters.split(";") or "format=json" in parameters.split("&")


class Agent:
    """One drone's agent. `run(stop)` returns when `stop` is set or the recorded sources have ended."""

    def __init__(self, config: AgentConfig, *, camera: FrameSource | None = None,
                 notifier: Notifier | None = None, exit_when_replayed: bool = False,
                 on_own_landmark: Callable[[models.LandmarkDescriptor, Observation], None] | None = None) -> None:
        """`camera` replaces the configured source (a simulator's); `on_own_landmark` hears each own
        landmark once it is committed (a simulator records its ground truth there)."""
        self.config = config
        self.on_own_landmark = on_own_landmark
        self.id = config.agent.id
        self.swarm = config.agent.swarm
        self.camera: FrameSource = camera or CameraSource(
            config.camera.source, fps=config.camera.fps, realtime=config.camera.realtime
        )
        self.notifier = notifier or Notifier()
        self.exit_when_replayed = exit_when_replayed
        perception = config.perception
        intrinsics = config.camera.intrinsics
        self.pipeline = LandmarkPipeline(
            grid=Grid(perception.grid, perception.grid, perception.sub_grid, perception.sub_grid),
            k_sigma=perception.k_sigma,
            warmup=perception.warmup_frames,
            duplicate_threshold=perception.duplicate_threshold,
            duplicate_radius_m=perception.duplicate_radius_m,
            camera=None if intrinsics is None else CameraIntrinsics(intrinsics.fx, intrinsics.fy,
                                                                    intrinsics.cx, intrinsics.cy),
            hfov_deg=config.camera.hfov_deg,
            scheme=MAP_SCHEME,
        )
        replay = not self.camera.live
        self.poses = PoseFeed(make_estimator(config.mavlink.estimator), capacity=1 << 17 if replay else 4096)
        self.map = MapService(self.id, self.swarm, mapping_params(config.mapping), config.mapping.rebuild_interval_s,
                              config.mapping.build_share, self._map_built, self._hint_found)
        self.own_landmarks = 0
        self.peer_landmarks = 0
        self._key = b""
        self._store: StateStore | None = None
        self._driver: GossipDriver | None = None
        self._link: ZenohLink | None = None
        self._mavlink: MavlinkSource | None = None
        self._pending_peers: list[HeldLandmark] = []
        self._commits: set[asyncio.Task[None]] = set()  # own landmarks and hints being committed
        self._own: OwnRecordCommits | None = None  # landmarks and hints share one seq space
        self._pose_waiter: tuple[float, asyncio.Future[None]] | None = None  # (frame time, woken once covered)
        self.frame_waits: Counter[str] = Counter()  # seconds the frame loop waited, by what it waited for
        self.seconds_to_durable = 0.0  # summed over own landmarks, from kept to committed
        self._started_at = 0.0
        # RDE, in order, off the loop that routes everything else.
        self._perception = ThreadPoolExecutor(max_workers=1, thread_name_prefix="perception")

    # --- the run ------------------------------------------------------------------------------

    async def run(self, stop: asyncio.Event) -> None:
        """Open state, the Zenoh session and the sources; route events until `stop` is set."""
        loop = asyncio.get_running_loop()
        self._started_at = loop.time()
        self._key = load_swarm_key(self.config.agent.key_file)
        zenoh_config = config_from_inserts(self.config.zenoh.json5_inserts(), self.config.zenoh.config_file)
        store = StateStore(Path(self.config.agent.state_dir), self.id, self.swarm)
        self._store = store
        try:
            core = GossipCore(self.id, random.Random(_seed(self.id)), loop.time(), self._gossip_config())
            driver = GossipDriver(core, self.swarm, self._encode, self._peer_landmark,
                                  query_timeout=self.config.gossip.fetch_timeout_s)
            self._driver = driver
            self._own = OwnRecordCommits(store, self._encode, driver.add_local, self.config.camera.jpeg_quality)
            self._restore(store, core)
            with ZenohLink(zenoh_config, self.swarm, self.id, self._decode, driver) as link:
                self._link = link
                driver.attach(link)
                link.serve(KeyKind.STATUS, self._serve_status)
                link.serve(KeyKind.MAP, self._serve_map)
                link.serve(KeyKind.IMAGE, self._serve_image)
                await self._run_sources(stop, loop)
                driver.stop()
                self._link = None
            await self._flush_peers()
        finally:
            store.close()
            self._store = None

    async def _run_sources(self, stop: asyncio.Event, loop: asyncio.AbstractEventLoop) -> None:
        mavlink = MavlinkSource(self.config.mavlink.connection, loop, self._mavlink_batch,
                                silence_s=self.config.mavlink.silence_timeout_s,
                                reconnect_after_s=max(10.0, self.config.mavlink.silence_timeout_s),
                                replay_speed=1.0 if self.config.mavlink.realtime else None)
        self._mavlink = mavlink
        mavlink.start()
        self.camera.start()
        self.notifier.ready(f"agent {self.id} in swarm {self.swarm}")
        log.info("agent started id=%s swarm=%s own=%d peers=%d", self.id, self.swarm,
                 self.own_landmarks, self.peer_landmarks)
        tasks = [
            asyncio.create_task(self._frames(stop), name="frames"),
            asyncio.create_task(self.map.run(stop, self._key), name="map"),
            asyncio.create_task(self._flush_peers_forever(stop), name="state"),
            asyncio.create_task(keep_watchdog(self.notifier, stop), name="watchdog"),
            asyncio.create_task(trim_heap_forever(stop), name="heap"),
        ]
        try:
            await stop.wait()
        finally:
            self.notifier.stopping(f"agent {self.id} stopping")
            stop.set()
            self.camera.stop()
            mavlink.stop()
            for task in tasks:
                task.cancel()
            results = await asyncio.gather(*tasks, return_exceptions=True)
            await asyncio.gather(*self._commits, return_exceptions=True)  # commits in flight finish
            self._perception.shutdown(wait=False, cancel_futures=True)
            if self._own is not None:
                self._own.close()
            for task, result in zip(tasks, results):
                if isinstance(result, Exception):
                    log.error("task %s failed: %r", task.get_name(), result)
            log.info("agent stopped id=%s own=%d peers=%d", self.id, self.own_landmarks, self.peer_landmarks)
            if self._driver is not None:
                log.info("gossip counters: %s", " ".join(f"{name}={value}" for name, value
                                                         in sorted(self._driver.core.counters.items())))

    def _gossip_config(self) -> GossipConfig:
        section = self.config.gossip
        return GossipConfig(trickle=TrickleParams(imin=section.digest_min_interval_s,
                                                  imax=section.digest_max_interval_s),
                            # A backstop for a query whose end never reaches the loop: it must not fire
                            # while the query (fetch_timeout_s long) may still be answered, or the
                            # second ask brings duplicates (489 early asks in a 50-drone run).
                            fetch_timeout=section.fetch_timeout_s + 2 * QUERY_END_MARGIN_S)

    def _restore(self, store: StateStore, core: GossipCore) -> None:
        """Everything held before a restart goes back into gossip and the map, nothing re-published."""
        for held in store.all_landmarks():
            try:
                record = codec.decode(held.blob, self._key, swarm=self.swarm,
                                      keyexpr=ParsedKey(self.swarm, KeyKind.LANDMARK, held.origin, held.seq))
            except ProtocolError as error:
                log.error("state holds an unreadable record %s/%d: %s", held.origin, held.seq, error)
                continue
            core.restore(held.origin, held.seq, held.blob)
            if isinstance(record, models.PairHint):
                self.map.add_hint(record)
                continue
            assert isinstance(record, models.LandmarkDescriptor)
            self.map.add(record)
            if held.origin == self.id:
                self.own_landmarks += 1
                if record.scheme == self.pipeline.scheme:  # histograms of another scheme don't compare
                    self.pipeline.remember(np.frombuffer(record.histogram, dtype=np.uint8), record.position)
            else:
                self.peer_landmarks += 1

    # --- own landmarks ------------------------------------------------------------------------

    async def _frames(self, stop: asyncio.Event) -> None:
        """Every frame through the pipeline; a landmark is placed with the pose at its capture time.

        RDE runs in the perception thread, a few frames ahead of placement; only a frame that ends a
        drop waits, for the pose of the drop's minimum (an earlier frame, almost always covered
        already), and commits run beside this loop. On a crowded machine, detection on the loop and
        a wait per frame for telemetry and the disk made the camera skip most frames.
        """
        wait_s = LIVE_POSE_WAIT_S if self.camera.live else REPLAY_POSE_WAIT_S
        loop = asyncio.get_running_loop()
        detecting: deque[asyncio.Future[list[LandmarkCandidate]]] = deque()
        last_t: float | None = None
        frames = self.camera.frames()
        while (frame := await self._waited("the camera", anext(frames, None))) is not None:
            last_t = frame.t
            detecting.append(loop.run_in_executor(self._perception, self.pipeline.detect, frame.image, frame.t))
            while detecting and (detecting[0].done() or len(detecting) > MAX_FRAMES_IN_DETECTION):
                await self._place(await self._waited("detection", detecting.popleft()), wait_s)
            if stop.is_set():
                return
        while detecting:
            await self._place(await detecting.popleft(), wait_s)
        if last_t is not None:
            await self._wait_for_pose(last_t, wait_s)
        for observation in self.pipeline.finish(self.poses.at):
            await self._publish_beside(observation)
        # The stream's summary counts every landmark it made: those still committing first (up to
        # MAX_OWN_COMMITS of them; a replay's status read at this line missed 13 of 133).
        await asyncio.gather(*self._commits, return_exceptions=True)
        # Nothing of the flight is left to keep the CPU for: the map catches up at its full share.
        self.map.catch_up()
        health = self.camera.health
        log.info("camera source ended: %s after %d frames (%d dropped, %d unreadable); %d landmarks, "
                 "skipped %s; the frame loop waited %s", health.state, health.frames, health.dropped,
                 health.unreadable, self.own_landmarks, dict(self.pipeline.skipped),
                 ", ".join(f"{s:.1f} s for {what}" for what, s in self.frame_waits.most_common()) or "never")
        if self.own_landmarks:
            log.info("own landmarks: %d in %d commits, %.2f s from kept to durable on average",
                     self.own_landmarks, self._own.groups if self._own is not None else 0,
                     self.seconds_to_durable / self.own_landmarks)
        if self.exit_when_replayed:
            await self._settle()
            stop.set()

    async def _wait_for_pose(self, t: float, timeout: float) -> None:
        """Hold a frame until the poses reach its time (bounded): a replayed log may lag the frames."""
        if self._poses_cover(t):
            return
        waiter: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._pose_waiter = (t, waiter)
        try:
            await self._waited("poses", asyncio.wait_for(waiter, timeout))
        except TimeoutError:
            pass
        finally:
            self._pose_waiter = None

    def _poses_cover(self, t: float) -> bool:
        span = self.poses.span()
        finished = self._mavlink is not None and self._mavlink.finished
        return finished or (span is not None and span[1] >= t)

    def _mavlink_batch(self, messages: list[object]) -> None:
        """Poses in; the waiting frame (if any) is woken here, with no task or lock per batch."""
        if self.poses.feed(messages) and self._pose_waiter is not None:
            t, waiter = self._pose_waiter
            if not waiter.done() and self._poses_cover(t):
                waiter.set_result(None)

    async def _place(self, candidates: list[LandmarkCandidate], wait_s: float) -> None:
        """Detected candidates placed with their poses, filtered, and committed beside the loop."""
        if not candidates:
            return
        await self._wait_for_pose(max(candidate.t for candidate in candidates), wait_s)
        for observation in self.pipeline.observe(candidates, self.poses.at):
            await self._publish_beside(observation)

    async def _publish_beside(self, observation: Observation) -> None:
        """Commit and publish an own landmark in its own task; wait only while MAX_OWN_COMMITS are open."""
        self._beside(self._publish_own(observation))
        while len(self._commits) > MAX_OWN_COMMITS:
            await self._waited("commits", asyncio.wait(tuple(self._commits), return_when=asyncio.FIRST_COMPLETED))

    async def _waited(self, what: str, awaitable: Awaitable[T]) -> T:
        """Await `awaitable`, adding the time it took to frame_waits[what] (what slows the camera)."""
        start = time.monotonic()
        try:
            return await awaitable
        finally:
            self.frame_waits[what] += time.monotonic() - start

    def _beside(self, work: Coroutine[Any, Any, None]) -> None:
        """Run a commit as a task the stop waits for; commits take their seq in the order they start."""
        task = asyncio.get_running_loop().create_task(work)
        self._commits.add(task)
        task.add_done_callback(self._commits.discard)

    async def _publish_own(self, observation: Observation) -> None:
        """Number, encode and commit the landmark with its JPEG, then publish it: state first, so
        nothing is lost. Landmarks take seqs in the order they were observed."""
        assert self._own is not None
        asked = time.monotonic()
        descriptor = await self._own.commit(lambda seq: models.LandmarkDescriptor(
            origin=self.id, seq=seq, captured_at=max(0.0, observation.captured_at),
            position=observation.position, sigma=observation.sigma, scheme=MAP_SCHEME,
            histogram=observation.histogram.tobytes(), density=observation.density, has_image=True,
        ), observation.frame)
        self.seconds_to_durable += time.monotonic() - asked
        assert isinstance(descriptor, models.LandmarkDescriptor)
        self.map.add(descriptor)
        self.own_landmarks += 1
        if self.on_own_landmark is not None:
            self.on_own_landmark(descriptor, observation)
        log.info("landmark origin=%s seq=%d at=(%.1f, %.1f) sigma=%.1f", self.id, descriptor.seq,
                 observation.position[0], observation.position[1], observation.sigma)

    def _hint_found(self, pair: tuple[str, str], matches: tuple[tuple[int, int], ...]) -> None:
        """The map's own search found an alignment worth telling: publish it (off this callback)."""
        self._beside(self._publish_hint(pair, matches))

    async def _publish_hint(self, pair: tuple[str, str], matches: tuple[tuple[int, int], ...]) -> None:
        """Number, commit and publish a pair hint like a landmark; the map takes it back as any peer's."""
        if self._own is None:
            return
        hint = await self._own.commit(
            lambda seq: models.PairHint(origin=self.id, seq=seq, a=pair[0], b=pair[1], matches=matches), None)
        assert isinstance(hint, models.PairHint)
        self.map.add_hint(hint)
        log.info("pair hint origin=%s seq=%d pair=%s/%s matches=%d", self.id, hint.seq, pair[0], pair[1], len(matches))

    async def _settle(self) -> None:
        """After a replay: let the last map build and the hints it found finish before the run ends."""
        while self.map_busy:
            await asyncio.sleep(0.05)

    @property
    def map_busy(self) -> bool:
        """The map is not done with what the agent holds: a build runs or waits, or an own record is
        still being committed (a hint the last build found comes back to the map from its commit)."""
        return self.map.busy or bool(self._commits)

    # --- peers' landmarks ---------------------------------------------------------------------

    def _peer_landmark(self, received: Received) -> None:
        """A new peer record (landmark or pair hint), verified and held by the core: queue it for state, map it."""
        record = received.message
        assert isinstance(record, (models.LandmarkDescriptor, models.PairHint))
        self._pending_peers.append(HeldLandmark(record.origin, record.seq, received.payload))
        if isinstance(record, models.PairHint):
            self.map.add_hint(record)
            return
        self.map.add(record)
        self.peer_landmarks += 1

    async def _flush_peers_forever(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            await asyncio.sleep(PEER_FLUSH_S)
            await self._flush_peers()

    async def _flush_peers(self) -> None:
        """Write the peers' landmarks received since the last flush, in one transaction."""
        if not self._pending_peers or self._store is None:
            return
        batch, self._pending_peers = self._pending_peers, []
        await asyncio.to_thread(self._store.add_peers, batch)

    # --- codec --------------------------------------------------------------------------------

    def _encode(self, message: models.Message) -> bytes:
        return codec.encode(message, self._key, swarm=self.swarm)

    def _decode(self, key: ParsedKey, payload: bytes) -> models.Message:
        return codec.decode(payload, self._key, swarm=self.swarm, keyexpr=key)

    # --- what operators see -------------------------------------------------------------------

    def _map_built(self, result: MapResult) -> None:
        log.debug("map rebuilt hash=%s landmarks=%d fused=%d in %.2fs", result.digest,
                  result.landmarks, result.fused, result.build_s)

    def status(self) -> models.Status:
        """The agent's status as operators and the simulator read it."""
        loop = asyncio.get_running_loop()
        latest = self.map.latest
        aligned = tuple(sorted(o for o in (latest.aligned if latest else ()) if o != self.id))
        known = set(latest.frames) - {self.id} if latest is not None else set()
        if not aligned:
            alignment = models.Alignment.ALONE
        elif set(aligned) >= known:
            alignment = models.Alignment.ALIGNED
        else:
            alignment = models.Alignment.PARTIAL
        link = self._link
        rejected = dict(link.rejections()) if link is not None else {}
        newest = self.poses.history.span()
        position = None
        if newest is not None:
            pose = self.poses.history.at(newest[1])
            position = (pose.north, pose.east, pose.down)
        return models.Status(
            agent=self.id,
            uptime_s=max(0.0, loop.time() - self._started_at),
            own_landmarks=self.own_landmarks,
            peer_landmarks=self.peer_landmarks,
            fused_landmarks=latest.fused if latest else 0,
            mapped_landmarks=latest.landmarks if latest else 0,
            peers_seen=tuple(sorted(self._driver.core.peers)) if self._driver else (),
            alignment=alignment,
            consensus_origin=latest.consensus_origin if latest else None,
            aligned_origins=aligned,
            traffic=link.traffic() if link is not None else {},
            rejected={reason[:32]: count for reason, count in rejected.items()},
            sources=self._source_health(),
            map_hash=latest.digest if latest is not None else "",
            position=position,
            map_busy=self.map_busy,
        )

    def _source_health(self) -> dict[str, models.SourceHealth]:
        camera = self.camera.health
        healthy = camera.state == "ok"  # the last error is history once frames flow again
        detail = camera.state if healthy else f"{camera.state} {camera.last_error}"
        sources = {"camera": models.SourceHealth(ok=healthy, detail=detail[:120].strip())}
        if self._mavlink is not None:
            state = self._mavlink.state
            sources["mavlink"] = models.SourceHealth(ok=state is LinkState.LIVE,
                                                     detail=f"{state.name.lower()} {self._mavlink.error or ''}"[:120].strip())
        return sources

    def _reply(self, key: str, message: models.Message, query: IncomingQuery) -> list[tuple[str, bytes]]:
        if wants_json(query.parameters):
            return [(key, json.dumps(codec.to_jsonable(message), separators=(",", ":")).encode())]
        return [(key, self._encode(message))]

    def _serve_status(self, query: IncomingQuery) -> list[tuple[str, bytes]]:
        return self._reply(status_key(self.swarm, self.id), self.status(), query)

    def _serve_map(self, query: IncomingQuery) -> list[tuple[str, bytes]]:
        latest = self.map.latest
        if latest is None or latest.snapshot is None:
            return []
        key = map_key(self.swarm, self.id)
        if wants_json(query.parameters):  # rare (operators' tools): decode the sealed snapshot for it
            return self._reply(key, self._decode(key, latest.snapshot), query)
        return [(key, latest.snapshot)]

    def _serve_image(self, query: IncomingQuery) -> list[tuple[str, bytes]]:
        """One own landmark's JPEG, for a concrete key only: a wildcard never dumps every image."""
        try:
            parsed = parse_key(query.key)
        except ProtocolError:
            return []
        if parsed.seq is None or parsed.agent != self.id or self._store is None:
            return []
        jpeg = self._store.own_image(parsed.seq)
        if jpeg is None:
            return []
        image = models.LandmarkImage(origin=self.id, seq=parsed.seq, jpeg=jpeg)
        return self._reply(image_key(self.swarm, self.id, parsed.seq), image, query)


def _seed(agent_id: str) -> int:
    """A per-agent seed for gossip's random choices, stable across restarts and processes."""
    return int.from_bytes(hashlib.blake2b(agent_id.encode(), digest_size=8).digest(), "big")

