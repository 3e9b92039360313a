"""The global-map builder in a process of its own, and the handle the agent keeps on it.

A rebuild is seconds of pure Python. In a thread of the agent it held the GIL that the event loop
(MAVLink, camera frames, gossip) needs: at nice 10 on a crowded machine the OS parked it while it
held the lock, and the loop waited (py-spy --gil at 50 drones: the map thread held the GIL 19 % of
the time for 8 % of the CPU). In its own process it takes only the CPU the OS gives it, and on a
multi-core drone it builds on another core.

The worker process (`python -m drone_agent.runtime.map_process`) reads requests on stdin and answers
on stdout, each a pickle framed by its 8-byte length: first the setup, then one build per (landmarks,
hints) batch; a CANCEL sent while a build runs stops its search between two pairs.
Only the agent that started it talks to it, through `MapWorker`. It speaks no protocol: it gets plain
rows and returns plain rows, and the agent seals the snapshots (runtime/map_service.py). Without the
pydantic models the worker starts 11 MB smaller, without OpenSSL (runtime/map_process.py) 5 MB more
(48 -> 32 MB RSS after its imports), and it holds no key.
"""
from __future__ import annotations

import asyncio
import fcntl
import logging
import math
import os
import pickle
import select
import signal
import struct
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import IO, BinaryIO

import numpy as np

from drone_agent.mapping import GlobalMap, GlobalMapBuilder, MapLandmark, MappingParams, Model, PairStats
from drone_agent.mapping.frame_graph import OriginFrame
from drone_agent.mapping.global_map import SearchStopped
from drone_agent.mapping.hints import PairHint
from drone_agent.mapping.landmark import HISTOGRAM_BINS, landmark_batch
from drone_agent.runtime.logging_setup import configure_logging

log = logging.getLogger(__name__)

MAP_SCHEME = "hsv888"
# At nice 0 the map took CPU from the frame loops: at 50 drones on 2 cores 7,932 landmarks against
# 10,148 and a fused RMS of 5.0 m against 1.7 m, for no faster convergence (70 s against 77-81 s).
MAP_PROCESS_NICE = 10
CLOSE_WAIT_S = 2.0
FRAME_HEADER = struct.Struct(">Q")
# A batch is ~600 bytes a landmark: 1.6 MB in a 64 KiB pipe took 42 s to cross at 50 drones on 2
# cores, each 64 KiB waiting for both processes to be scheduled again. 1 MiB is Linux's default cap
# for an unprivileged process (/proc/sys/fs/pipe-max-size).
PIPE_BYTES = 1 << 20
WRITE_SLICE_BYTES = 1 << 18
CANCEL = "cancel"  # the agent's request to stop the build under way
Pair = tuple[str, str]
Matches = tuple[tuple[int, int], ...]
# A descriptor as the worker needs it: (origin, seq, position, sigma, scheme, histogram). Plain tuples
# pickle in C; pydantic models took 16 s to unpickle 7000 fused landmarks.
LandmarkRow = tuple[str, int, tuple[float, float, float], float, str, bytes]
# A frame of the snapshot: x, y, z, yaw and the full rotation (row-major; None for the 4-DoF model).
FrameRow = tuple[float, float, float, float, tuple[float, ...] | None]
# A fused landmark: x, y, z, sigma and its sources' (origin, seq), as protocol.wire.FusedRow.
FusedRow = tuple[float, float, float, float, tuple[tuple[str, int], ...]]


@dataclass(frozen=True)
class Setup:
    """What the worker needs once: whose map it builds, how, and how many matches a hint may carry."""

    agent: str
    params: MappingParams
    max_hint_matches: int


@dataclass(frozen=True)
class MapResult:
    """One finished build: what the agent reports and serves, and what the build cost."""

    digest: str
    frames: dict[str, OriginFrame]
    pairs: dict[Pair, PairStats]
    consensus_origin: str
    aligned: tuple[str, ...]  # origins in the agent's own component (its snapshot's frames)
    fused: int  # fused landmarks in the snapshot
    rows: Snapshot | None  # the snapshot, when it differs from the last result's (None: the same)
    landmarks: int
    build_s: float
    build_cpu_s: float  # the worker's own CPU time: what the build really took from the machine
    findings: dict[Pair, Matches]  # what the agent's own search found that is worth publishing as hints
    # The build only searched: its findings go out as hints and the map is the last one, assembled
    # again once they come back (until then, one assembled now would be rebuilt at once).
    deferred: bool = False
    snapshot: bytes | None = None  # the snapshot sealed for the wire by MapService; None if over the cap


@dataclass(frozen=True)
class Cancelled:
    """The reply for a build stopped by a CANCEL, and the CPU it took."""

    build_cpu_s: float


def worth_publishing(previous: Matches | None, found: Matches) -> bool:
    """A finding goes out when it is the pair's first, or has a quarter more inliers than the last sent.

    Peers refit a hint over their own candidates, so an older hint of the same alignment already
    brings in the newer inliers: a hint per rebuild would cost bytes and tell nothing new.
    """
    if len(found) < 2:
        return False
    return previous is None or len(found) >= max(len(previous) + 2, 1.25 * len(previous))


def to_map_landmark(row: LandmarkRow) -> MapLandmark | None:
    """The mapping layer's view of a descriptor; None for histogram schemes the map cannot compare."""
    return to_map_landmarks([row])[0] if row[4] == MAP_SCHEME else None


def to_map_landmarks(rows: Sequence[LandmarkRow]) -> list[MapLandmark]:
    """The mapping layer's view of rows of MAP_SCHEME, built as one batch (landmark_batch)."""
    return landmark_batch(*landmark_columns(rows))


def landmark_columns(rows: Sequence[LandmarkRow]) -> tuple[list[str], list[int], np.ndarray, np.ndarray]:
    """Rows of MAP_SCHEME as the builder's columns: origins, seqs, positions and histograms."""
    for origin, seq, _position, _sigma, _scheme, histogram in rows:
        if len(histogram) != HISTOGRAM_BINS:  # joined, it would shift the bins of every row after it
            raise ValueError(f"landmark {origin}/{seq}: histogram must be {HISTOGRAM_BINS} bytes, got {len(histogram)}")
    return ([row[0] for row in rows], [row[1] for row in rows],
            np.array([row[2] for row in rows], dtype=np.float64).reshape(-1, 3),
            np.frombuffer(b"".join(row[5] for row in rows), dtype=np.uint8).reshape(-1, HISTOGRAM_BINS))


@dataclass(frozen=True)
class Snapshot:
    """The part of a built map in the agent's connected component, in its consensus frame, as rows."""

    consensus_origin: str
    map_hash: str
    frames: dict[str, FrameRow]
    landmarks: list[FusedRow]


def snapshot(agent: str, built: GlobalMap, sigmas: dict[tuple[str, int], float], full_rotation: bool) -> Snapshot:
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
        frames[origin] = (x, y, z, math.remainder(transform.yaw, math.tau), rotation)
    fused: list[FusedRow] = []
    for lm in built.landmarks:
        if lm.frame == root:
            x, y, z = lm.position.tolist()
            sources = lm.sources
            sigma = (sigmas.get(sources[0], 0.0) if len(sources) == 1  # most: one sighting, no generator
                     else min([sigmas.get(source, 0.0) for source in sources]) / math.sqrt(len(sources)))
            fused.append((x, y, z, sigma, sources))
    return Snapshot(root, built.digest, frames, fused)


class MapBuilding:
    """The worker's state: the builder and what it was fed. Pure: no process, no I/O."""

    def __init__(self, setup: Setup, always_assemble: bool = False) -> None:
        """`always_assemble` assembles a map even when its findings are about to come back (the bench's baseline)."""
        self.setup = setup
        self._always_assemble = always_assemble
        self._builder = GlobalMapBuilder(setup.params, searcher=setup.agent)
        self._full_rotation = setup.params.model is Model.RIGID6
        self._sigmas: dict[tuple[str, int], float] = {}
        self._held = 0
        self._unsupported: set[str] = set()  # histogram schemes seen that the map cannot compare
        self._published: dict[Pair, Matches] = {}  # per own pair, the matches last sent (or held) as a hint
        self._last: MapResult | None = None  # the last build that assembled a map
        # The map of the last snapshot: (map, consensus origin, aligned origins, fused count).
        self._served: tuple[GlobalMap, str, tuple[str, ...], int] | None = None

    @property
    def builder(self) -> GlobalMapBuilder:
        """The global map builder this worker feeds (benchmarks read its counters)."""
        return self._builder

    def build(self, rows: Sequence[LandmarkRow], hints: Sequence[PairHint],
              should_stop: Callable[[], bool] | None = None) -> MapResult:
        """Take a batch in and rebuild; SearchStopped if `should_stop` says so during the search (the
        batch is kept: the next build goes on from there)."""
        started, started_cpu = time.perf_counter(), time.process_time()
        mapped, sigma_changed = [], False
        for row in rows:
            if row[4] != MAP_SCHEME:
                if row[4] not in self._unsupported:
                    self._unsupported.add(row[4])
                    log.warning("landmarks of histogram scheme %r are held but not mapped (the map compares %s)",
                                row[4][:32], MAP_SCHEME)
                continue
            key = (row[0], row[1])
            sigma_changed = sigma_changed or self._sigmas.get(key, row[3]) != row[3]  # a held one, again
            self._sigmas[key] = row[3]
            mapped.append(row)
        self._held += self._builder.add_columns(*landmark_columns(mapped))
        self._builder.add_hints(hints)
        self._published.update((hint.pair, hint.matches) for hint in hints if hint.publisher == self.setup.agent)
        self._builder.search(should_stop)
        news = {pair: found for pair, found in self._builder.findings(self.setup.max_hint_matches).items()
                if worth_publishing(self._published.get(pair), found)}
        self._published.update(news)
        if news and self._last is not None and not sigma_changed and not self._always_assemble:
            return replace(self._last, build_s=time.perf_counter() - started,
                           build_cpu_s=time.process_time() - started_cpu, findings=news, deferred=True)
        built = self._builder.build()
        rows = None  # the same map as last time (and no sigma changed): the snapshot already sent serves
        if self._served is None or self._served[0] is not built or sigma_changed:
            rows = snapshot(self.setup.agent, built, self._sigmas, self._full_rotation)
            self._served = (built, rows.consensus_origin, tuple(rows.frames), len(rows.landmarks))
        _, consensus, aligned, fused = self._served
        self._last = MapResult(built.digest, built.frames, built.pairs, consensus, aligned, fused, None, self._held,
                               time.perf_counter() - started, time.process_time() - started_cpu, news)
        return replace(self._last, rows=rows)  # the rows cross once; the worker keeps no copy


# --- framing: both ends -------------------------------------------------------------------------

def frame(obj: object) -> tuple[bytes, bytes]:
    """One message on the pipe: its length, then its pickle. Apart: joined, a batch of megabytes
    would be copied once more."""
    body = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return FRAME_HEADER.pack(len(body)), body


class Requests:
    """The worker's end of the request pipe, read without read-ahead: between pairs a build can ask
    whether a message waits (only a cancel can come while the agent waits for a result)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def waiting(self) -> bool:
        """True if a message (or the end of the stream) is there to read."""
        return bool(select.select([self.fd], [], [], 0)[0])

    def read_frame(self) -> object | None:
        """The next message; None at a clean end of stream."""
        header = self._read_exactly(FRAME_HEADER.size)
        if header is None:
            return None
        (size,) = FRAME_HEADER.unpack(header)
        body = self._read_exactly(size)
        if body is None:
            raise EOFError("map worker: the request pipe ended inside a message")
        return pickle.loads(body)

    def _read_exactly(self, size: int) -> bytes | None:
        parts, left = [], size
        while left:
            part = os.read(self.fd, min(left, PIPE_BYTES))
            if not part:
                return None
            parts.append(part)
            left -= len(part)
        return b"".join(parts)


def widen_pipe(pipe: IO[bytes] | None) -> None:
    """Let the pipe hold PIPE_BYTES, where the OS allows it; a narrower pipe is only slower."""
    if pipe is None:  # a transport that names no pipe
        return
    try:
        fcntl.fcntl(pipe.fileno(), fcntl.F_SETPIPE_SZ, PIPE_BYTES)
    except (AttributeError, OSError):  # not Linux, not a pipe, or over the system's cap
        pass


def serve(requests: Requests, replies: BinaryIO) -> None:
    """The worker's loop: the setup, then a result for every batch, until the agent closes the pipe.

    A CANCEL that comes during a build stops its search (the reply is Cancelled; what it took in and
    the pairs it finished are kept); one that comes after the build ended is read and dropped.
    """
    setup = requests.read_frame()
    if not isinstance(setup, Setup):
        raise SystemExit("map worker: the first message must be the setup")
    building = MapBuilding(setup)
    while (request := requests.read_frame()) is not None:
        if request == CANCEL:
            continue
        rows, hints = request  # type: ignore[misc]
        started_cpu = time.process_time()
        try:
            reply: MapResult | Cancelled = building.build(rows, hints, requests.waiting)
        except SearchStopped:
            reply = Cancelled(time.process_time() - started_cpu)
        replies.writelines(frame(reply))
        replies.flush()


def main() -> None:
    # Its lifetime is the agent's: it ends when its stdin closes. Ctrl-C in a terminal or systemd's
    # SIGTERM to the whole unit must not kill it under a build the agent is waiting for.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        os.nice(MAP_PROCESS_NICE)  # the map yields the CPU to the agent's sources and network
    except OSError:
        pass
    configure_logging("INFO")  # on the agent's stderr, in its format
    replies = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    widen_pipe(replies)  # the agent widens the other way: it writes first
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # a stray print must not corrupt the replies
    try:
        serve(Requests(sys.stdin.fileno()), replies)
    except BrokenPipeError:  # the agent is gone
        pass


# --- the agent's side -----------------------------------------------------------------------------

class MapWorker:
    """The agent's handle on its worker process: start it, ask for builds, close it.

    If the process dies (killed, out of memory), the next build starts a new one and feeds it
    everything sent so far, so no landmark or hint is lost to a crash.
    """

    def __init__(self, setup: Setup) -> None:
        self.setup = setup
        self.restarts = 0
        self._process: asyncio.subprocess.Process | None = None
        self._sent_rows: list[LandmarkRow] = []
        self._sent_hints: list[PairHint] = []
        self._awaiting = False  # a request is sent whole and its result not read yet
        self._cancel_asked = False

    @property
    def pid(self) -> int | None:
        return self._process.pid if self._process is not None else None

    async def start(self) -> None:
        """Start the process ahead of the first build: its imports take a while on a crowded machine."""
        if self._process is None:
            await self._start()

    @property
    def cancel_possible(self) -> bool:
        """A request is sent whole, its result not read yet, and no cancel asked for it."""
        return self._awaiting and not self._cancel_asked

    def cancel(self) -> bool:
        """Ask the worker to stop the build it is on (its batch stays taken in): the build then answers
        Cancelled. False if no build is waiting for its result, or it was asked already."""
        process = self._process
        if not self.cancel_possible or process is None or process.stdin is None:
            return False
        self._cancel_asked = True
        process.stdin.writelines(frame(CANCEL))  # small: the pipe takes it whole, no drain to wait for
        return True

    async def build(self, rows: list[LandmarkRow], hints: list[PairHint]) -> MapResult | Cancelled:
        """Send a batch and wait for its build (or its cancellation); a dead worker is replaced and
        refilled once."""
        self._sent_rows.extend(rows)
        self._sent_hints.extend(hints)
        if self._process is None:
            await self._start()
            rows, hints = self._sent_rows, self._sent_hints
        try:
            return await self._ask(rows, hints)
        except (ConnectionError, asyncio.IncompleteReadError) as error:
            code = await self._reap()
            log.error("map worker died (exit %s: %r); restarting it with %d landmarks and %d hints",
                      code, error, len(self._sent_rows), len(self._sent_hints))
            self.restarts += 1
            await self._start()
            return await self._ask(self._sent_rows, self._sent_hints)

    async def close(self) -> None:
        """End the worker: it exits when its stdin closes, or is killed after CLOSE_WAIT_S (state is
        all in the agent's SQLite, so a build cut short loses nothing)."""
        process, self._process = self._process, None
        if process is None:
            return
        if process.stdin is not None:
            process.stdin.close()
        try:
            await asyncio.wait_for(process.wait(), CLOSE_WAIT_S)
        except TimeoutError:
            process.kill()
            await process.wait()

    async def _start(self) -> None:
        self._process = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "drone_agent.runtime.map_process",
            stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE)
        assert self._process.stdin is not None
        widen_pipe(self._process.stdin.transport.get_extra_info("pipe"))
        await self._send(self.setup)

    async def _send(self, obj: object) -> None:
        """One message to the worker, its pickle in slices: the pipe's transport copies what the pipe
        cannot take at once, and the first batch after a flight is megabytes."""
        assert self._process is not None and self._process.stdin is not None
        stdin = self._process.stdin
        header, body = frame(obj)
        stdin.write(header)
        view = memoryview(body)
        for start in range(0, len(view), WRITE_SLICE_BYTES):
            stdin.write(view[start:start + WRITE_SLICE_BYTES])
            await stdin.drain()

    async def _ask(self, rows: list[LandmarkRow], hints: list[PairHint]) -> MapResult | Cancelled:
        process = self._process
        assert process is not None and process.stdin is not None and process.stdout is not None
        await self._send((rows, hints))
        self._awaiting, self._cancel_asked = True, False
        try:
            (size,) = FRAME_HEADER.unpack(await process.stdout.readexactly(FRAME_HEADER.size))
            result = pickle.loads(await process.stdout.readexactly(size))
        finally:
            self._awaiting = False
        assert isinstance(result, (MapResult, Cancelled))
        return result

    async def _reap(self) -> int | None:
        process, self._process = self._process, None
        if process is None:
            return None
        if process.returncode is None:
            process.kill()
        return await process.wait()

