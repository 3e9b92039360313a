"""MapService: rebuilds off the loop, findings published as hints, and hints taken back into the map."""
from __future__ import annotations

import asyncio
import fcntl
import os
import pickle
import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np
import pytest

from drone_agent.mapping import MappingParams
from drone_agent.mapping.landmark import MapLandmark
from drone_agent.runtime.map_service import (MAX_HINT_CANCELS, MapResult, MapService, landmark_row, seal_snapshot,
                                              snapshot_message, to_map_hint)
from drone_agent.mapping.hints import PairHint
from drone_agent.runtime.map_worker import (CANCEL, FRAME_HEADER, PIPE_BYTES, Cancelled, MapBuilding, MapWorker,
                                           Requests, Setup, frame, serve, to_map_landmark, to_map_landmarks,
                                           widen_pipe, worth_publishing)
from protocol import codec, models
from protocol.keys import map_key
from test_global_map_hints import found_by, strip_landmarks

BOUND_S = 60.0
needs_wide_pipes = pytest.mark.skipif(not Path("/proc/sys/fs/pipe-max-size").exists()
                                      or int(Path("/proc/sys/fs/pipe-max-size").read_text()) < PIPE_BYTES,
                                      reason="needs Linux with pipes of PIPE_BYTES allowed")
SWARM = "test"
KEY = bytes(range(32))


def test_a_finding_is_published_when_first_or_a_quarter_larger() -> None:
    four = ((1, 1), (2, 2), (3, 3), (4, 4))
    assert not worth_publishing(None, ((1, 1),))
    assert worth_publishing(None, four)
    assert not worth_publishing(four, four[:3] + ((9, 9),))
    assert not worth_publishing(four, four + ((5, 5),))
    assert worth_publishing(four, four + ((5, 5), (6, 6)))


def descriptor(landmark: MapLandmark) -> models.LandmarkDescriptor:
    x, y, z = (float(v) for v in landmark.position)
    return models.LandmarkDescriptor(origin=landmark.origin, seq=landmark.seq, captured_at=1.0, position=(x, y, z),
                                     sigma=0.5, scheme="hsv888", histogram=landmark.histogram.tobytes(),
                                     density=0.5, has_image=False)


async def built_once(service: MapService, landmarks: list[models.LandmarkDescriptor],
                     results: list[MapResult]) -> tuple[asyncio.Event, asyncio.Task[None], float]:
    """Queue `landmarks`, run `service` and wait (up to BOUND_S) for its first result in `results`:
    the event that stops it, its task, and the test's deadline on the loop's clock."""
    for landmark in landmarks:
        service.add(landmark)
    stop = asyncio.Event()
    run = asyncio.create_task(service.run(stop, KEY))
    loop = asyncio.get_running_loop()
    deadline = loop.time() + BOUND_S
    while not results and loop.time() < deadline:
        await asyncio.sleep(0.05)
    return stop, run, deadline


def test_a_build_that_changes_nothing_sends_no_snapshot_but_a_new_sigma_does() -> None:
    """A republished hint leaves the map as it was: no new snapshot rows (the agent serves the ones it
    sealed), and a fresh worker's are the same. A record again with another sigma is the same map
    (sigma is not in it) but another snapshot. The rows seal into the map message they describe."""
    rows = [landmark_row(descriptor(lm)) for lm in strip_landmarks()]
    good = found_by("o0", strip_landmarks(), ("o0", "o1"))
    building = MapBuilding(Setup("o2", MappingParams(), models.MAX_HINT_MATCHES))
    first = building.build(rows, [PairHint("o0", 3, "o0", "o1", good)])
    again = building.build([], [PairHint("o0", 4, "o0", "o1", good)])
    assert first.rows is not None and again.rows is None and again.digest == first.digest
    fresh = MapBuilding(Setup("o2", MappingParams(), models.MAX_HINT_MATCHES))
    assert fresh.build(rows, [PairHint("o0", 4, "o0", "o1", good)]).rows == first.rows
    origin, seq, position, sigma, scheme, histogram = next(row for row in rows if row[0] == "o2")  # its own
    with_new_sigma = building.build([(origin, seq, position, sigma + 1.0, scheme, histogram)], [])
    assert with_new_sigma.digest == first.digest and with_new_sigma.rows not in (None, first.rows)
    sealed = codec.decode(seal_snapshot("o2", SWARM, KEY, first.rows), KEY, swarm=SWARM, keyexpr=map_key(SWARM, "o2"))
    assert sealed == snapshot_message("o2", first.rows) and len(sealed.landmarks) == first.fused


def test_a_build_whose_findings_go_out_only_searches_and_the_map_is_assembled_once_they_come_back() -> None:
    """The map places origins through hints only, so one assembled before the searcher's own hints are
    back would be rebuilt at once: the build that finds them serves the last map, and the next one,
    with them, serves what one build of everything gives."""
    landmarks = strip_landmarks()
    rows = [landmark_row(descriptor(lm)) for lm in landmarks]
    mine = [row for row in rows if row[0] in ("o0", "o2", "o3")]
    building = MapBuilding(Setup("o0", MappingParams(), models.MAX_HINT_MATCHES))
    first = building.build(mine, [])
    found = building.build([row for row in rows if row[0] == "o1"], [])
    assert found.deferred and ("o0", "o1") in found.findings
    assert (found.digest, found.landmarks, found.rows) == (first.digest, first.landmarks, None)
    own = [PairHint("o0", 500 + k, a, b, matches) for k, ((a, b), matches) in enumerate(sorted(found.findings.items()))]
    back = building.build([], own)
    assert not back.deferred and back.findings == {} and back.landmarks == len(rows)
    assert back.frames["o1"].root == back.frames["o0"].root  # placed through the hint that came back
    at_once = MapBuilding(Setup("o0", MappingParams(), models.MAX_HINT_MATCHES))
    assert at_once.build(rows, own).digest == back.digest


def test_the_map_waits_for_its_findings_to_come_back_as_own_hints_before_assembling() -> None:
    """The agent commits a finding before the map takes it back (here 1 s, five times the hints' quiet
    time): the next build waits for it rather than assembling a map without it, then another with it."""
    async def scenario() -> tuple[MapResult, int]:
        landmarks = [descriptor(lm) for lm in strip_landmarks()]
        results: list[MapResult] = []
        seqs = iter(range(500, 600))

        def commit_then_take_back(pair: tuple[str, str], matches: tuple[tuple[int, int], ...]) -> None:
            hint = models.PairHint(origin="o0", seq=next(seqs), a=pair[0], b=pair[1], matches=matches)
            asyncio.get_running_loop().call_later(1.0, service.add_hint, hint)

        service = MapService("o0", SWARM, MappingParams(), 0.01, 1.0, results.append, commit_then_take_back,
                             hint_quiet_s=0.2)
        stop, run, deadline = await built_once(service, [d for d in landmarks if d.origin != "o1"], results)
        await asyncio.sleep(1.5)  # the first map's findings are back
        for d in landmarks:
            if d.origin == "o1":
                service.add(d)
        loop = asyncio.get_running_loop()
        while (results[-1].landmarks < len(landmarks) or service.busy) and loop.time() < deadline:
            await asyncio.sleep(0.05)
        builds = service.builds
        stop.set()
        await run
        return results[-1], builds

    last, builds = asyncio.run(scenario())
    # the first map and its hints' rebuild; the search that found o0-o1 (no map); the map with its hint
    assert builds == 4 and last.landmarks == len(strip_landmarks())
    assert last.frames["o1"].root == last.frames["o0"].root


def test_a_map_whose_findings_never_come_back_is_assembled_all_the_same() -> None:
    """No hint returns (nobody publishes them here): after the hints' quiet time the service builds the map
    of everything it holds instead of serving the last one for ever."""
    async def scenario() -> tuple[MapResult, bool, int]:
        landmarks = [descriptor(lm) for lm in strip_landmarks()]
        results: list[MapResult] = []
        service = MapService("o0", SWARM, MappingParams(), 0.01, 1.0, results.append, hint_quiet_s=0.2)
        stop, run, deadline = await built_once(service, [d for d in landmarks if d.origin != "o1"], results)
        for d in landmarks:
            if d.origin == "o1":
                service.add(d)
        loop = asyncio.get_running_loop()
        while (len(results) < 2 or service.busy) and loop.time() < deadline:
            await asyncio.sleep(0.05)
        builds, busy = service.builds, service.busy
        stop.set()
        await run
        return results[-1], busy, builds

    last, busy, builds = asyncio.run(scenario())
    assert not busy and builds == 3  # the first map, the search that found o0-o1, the map of everything
    assert last.landmarks == len(strip_landmarks())


def test_services_that_trade_only_hints_converge_on_one_aligned_map() -> None:
    async def fleet() -> dict[str, MapResult]:
        landmarks = [descriptor(lm) for lm in strip_landmarks()]
        names = sorted({d.origin for d in landmarks})
        latest: dict[str, MapResult] = {}
        services: dict[str, MapService] = {}
        seqs = iter(range(10_000, 20_000))

        def publisher(name: str) -> Callable[[tuple[str, str], tuple[tuple[int, int], ...]], None]:
            def publish(pair: tuple[str, str], matches: tuple[tuple[int, int], ...]) -> None:
                hint = models.PairHint(origin=name, seq=next(seqs), a=pair[0], b=pair[1], matches=matches)
                for service in services.values():
                    service.add_hint(hint)
            return publish

        for name in names:
            services[name] = MapService(name, SWARM, MappingParams(), 0.01, 1.0,
                                        lambda result, name=name: latest.__setitem__(name, result), publisher(name))
            for d in landmarks:
                services[name].add(d)
        stop = asyncio.Event()
        runs = [asyncio.create_task(service.run(stop, KEY)) for service in services.values()]
        loop = asyncio.get_running_loop()
        deadline = loop.time() + BOUND_S
        while loop.time() < deadline:
            await asyncio.sleep(0.05)
            if len(latest) == len(names) and not any(s.busy for s in services.values()):
                break
        stop.set()
        await asyncio.gather(*runs)
        return latest

    latest = asyncio.run(fleet())
    assert len({result.digest for result in latest.values()}) == 1
    result = next(iter(latest.values()))
    assert len({frame.root for frame in result.frames.values()}) == 1
    assert sum(stats.accepted for stats in result.pairs.values()) >= 3
    for name, r in latest.items():
        assert len(r.aligned) == 4 and r.snapshot is not None
        sealed = codec.decode(r.snapshot, KEY, swarm=SWARM, keyexpr=map_key(SWARM, name))
        assert isinstance(sealed, models.GlobalMap) and sealed.map_hash == r.digest and len(sealed.frames) == 4


def test_a_killed_map_worker_is_replaced_and_refilled_with_everything_sent() -> None:
    async def scenario() -> tuple[list[MapResult], int]:
        landmarks = [descriptor(lm) for lm in strip_landmarks()]
        results: list[MapResult] = []
        service = MapService("o0", SWARM, MappingParams(), 0.01, 1.0, results.append)
        stop, run, deadline = await built_once(service, landmarks[:-1], results)
        loop = asyncio.get_running_loop()
        assert service.worker is not None and service.worker.pid is not None
        os.kill(service.worker.pid, signal.SIGKILL)  # the worker this test's service started
        await asyncio.sleep(0.2)
        service.add(landmarks[-1])
        while len(results) < 2 and loop.time() < deadline:
            await asyncio.sleep(0.05)
        restarts = service.worker.restarts
        stop.set()
        await run
        return results, restarts

    results, restarts = asyncio.run(scenario())
    everything = len(strip_landmarks())
    assert len(results) == 2 and restarts == 1
    assert results[0].landmarks == everything - 1
    assert results[1].landmarks == everything  # the new worker got the first batch again, then the last one
    assert results[1].frames.keys() == results[0].frames.keys()


def test_the_map_worker_ignores_signals_and_ends_when_its_agent_closes_it() -> None:
    async def scenario() -> tuple[int, int, int]:
        rows = [landmark_row(descriptor(lm)) for lm in strip_landmarks()]
        worker = MapWorker(Setup("o0", MappingParams(), models.MAX_HINT_MATCHES))
        first = await worker.build(rows, [])
        assert worker.pid is not None
        pid = worker.pid
        for signum in (signal.SIGTERM, signal.SIGINT):  # systemd stopping the unit, Ctrl-C in a terminal
            os.kill(pid, signum)
        again = await worker.build([], [])
        assert again.digest == first.digest and worker.pid == pid
        await worker.close()
        return pid, worker.restarts, first.landmarks

    pid, restarts, held = asyncio.run(scenario())
    assert restarts == 0 and held == len(strip_landmarks())
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # closed and reaped


def test_the_map_worker_builds_the_same_map_without_openssl_loaded() -> None:
    """Its BLAKE2 digests are hashlib's own whichever backend the agent has; libcrypto stays out of it."""
    rows = [landmark_row(descriptor(lm)) for lm in strip_landmarks()]
    setup = Setup("o0", MappingParams(), models.MAX_HINT_MATCHES)

    async def scenario() -> tuple[str, str]:
        worker = MapWorker(setup)
        built = await worker.build(rows, [])
        assert worker.pid is not None
        mapped = Path(f"/proc/{worker.pid}/maps").read_text()
        await worker.close()
        return built.digest, mapped

    digest, mapped = asyncio.run(scenario())
    assert digest == MapBuilding(setup).build(rows, []).digest
    assert "libcrypto" not in mapped and "libssl" not in mapped


def pipe_bytes(path: str) -> int:
    """The capacity of the pipe at `path` (a /proc fd link), through a reader of our own that reads nothing."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        return fcntl.fcntl(fd, fcntl.F_GETPIPE_SZ)
    finally:
        os.close(fd)


@needs_wide_pipes
def test_both_pipes_to_the_map_worker_hold_a_mebibyte() -> None:
    """A batch of MBs crosses in a few turns of both processes, not in one turn per 64 KiB."""
    async def scenario() -> dict[str, int]:
        worker = MapWorker(Setup("o0", MappingParams(), models.MAX_HINT_MATCHES))
        await worker.start()
        pid = worker.pid
        await worker.build([landmark_row(descriptor(lm)) for lm in strip_landmarks()], [])  # it has widened its side
        pipes = {name: os.readlink(f"/proc/{pid}/fd/{name}") for name in os.listdir(f"/proc/{pid}/fd")}
        sizes = {name: pipe_bytes(f"/proc/{pid}/fd/{name}") for name, target in pipes.items()
                 if target.startswith("pipe:") and pipes.get("2") != target}  # stderr may be a pipe of pytest's
        await worker.close()
        return sizes

    sizes = asyncio.run(scenario())
    assert "0" in sizes and len(sizes) == 2, sizes  # requests in, and the replies' own copy of stdout
    assert set(sizes.values()) == {PIPE_BYTES}


@needs_wide_pipes
def test_a_cancel_stops_the_build_under_way_and_one_after_it_is_dropped() -> None:
    """The worker's loop in a thread, over real pipes, spoken to as the agent does. A cancel already
    waiting when the first build searches stops it; the next build goes on from what it took in; a
    cancel that comes between builds is dropped, and the build after it runs whole."""
    rows = [landmark_row(descriptor(lm)) for lm in strip_landmarks()]
    setup = Setup("o0", MappingParams(), models.MAX_HINT_MATCHES)
    request_read, request_write = os.pipe()
    reply_read, reply_write = os.pipe()
    with os.fdopen(request_write, "wb") as requests, os.fdopen(reply_read, "rb") as replies:
        widen_pipe(requests)  # the first build's batch and the cancel behind it, in the pipe at once
        worker = threading.Thread(target=serve_and_close, args=(request_read, os.fdopen(reply_write, "wb")))
        worker.start()

        def ask(*messages: object) -> object:
            for message in messages:
                requests.writelines(frame(message))
            requests.flush()
            (size,) = FRAME_HEADER.unpack(replies.read(FRAME_HEADER.size))
            return pickle.loads(replies.read(size))

        requests.writelines(frame(setup))
        answers = [ask((rows, []), CANCEL), ask(([], [])), ask(CANCEL, ([], []))]
        requests.close()
        worker.join(BOUND_S)
    whole = MapBuilding(setup).build(rows, [])
    assert not worker.is_alive()
    assert [type(answer) for answer in answers] == [Cancelled, MapResult, MapResult]
    assert answers[0].build_cpu_s > 0.0
    assert [answer.landmarks for answer in answers[1:]] == [len(rows)] * 2
    assert answers[1].digest == answers[2].digest == whole.digest


def serve_and_close(requests: int, replies: BinaryIO) -> None:
    """The worker's loop on these pipe ends, closing both when the requests end."""
    try:
        serve(Requests(requests), replies)
    finally:
        replies.close()
        os.close(requests)


def test_widening_what_is_not_a_pipe_changes_nothing(tmp_path: Path) -> None:
    widen_pipe(None)  # an event loop whose transport names no pipe
    with open(tmp_path / "plain", "wb") as plain:
        widen_pipe(plain)  # no error: a narrow pipe, or none, is only slower
        plain.write(b"still a file")
    assert (tmp_path / "plain").read_bytes() == b"still a file"


def test_rows_taken_as_one_batch_are_the_landmarks_taken_one_by_one_and_a_short_histogram_is_named() -> None:
    rows = [("d001", 3, (1.0, -2.0, 0.5), 1.5, "hsv888", bytes(range(256)) * 2),
            ("d000", 9, (0.0, 4.0, 0.0), 2.0, "hsv888", bytes(512))]
    one_by_one = [MapLandmark(o, q, np.array(p), np.frombuffer(h, dtype=np.uint8)) for o, q, p, _, _, h in rows]
    assert to_map_landmarks(rows) == one_by_one == [to_map_landmark(row) for row in rows]
    assert to_map_landmark(rows[0][:4] + ("rgb444", bytes(64))) is None
    with pytest.raises(ValueError, match="d000/9: histogram must be 512 bytes, got 511"):
        to_map_landmarks([rows[0], rows[1][:5] + (bytes(511),)])


def test_hints_that_come_in_a_burst_are_built_once_after_it_and_a_landmark_is_not_held_back() -> None:
    async def scenario() -> tuple[int, int, int]:
        landmarks = [descriptor(lm) for lm in strip_landmarks()]
        good = found_by("o0", strip_landmarks(), ("o0", "o1"))
        results: list[MapResult] = []
        service = MapService("o2", SWARM, MappingParams(), 0.01, 1.0, results.append,
                             hint_quiet_s=3.0, hint_wait_s=30.0)
        stop, run, deadline = await built_once(service, landmarks[:-1], results)
        loop = asyncio.get_running_loop()
        for seq in range(10):  # a hint every 0.1 s: never 3 s of quiet until the last
            service.add_hint(models.PairHint(origin="o0", seq=100 + seq, a="o0", b="o1", matches=good))
            await asyncio.sleep(0.1)
        during_burst = len(results)
        while len(results) < 2 and loop.time() < deadline:
            await asyncio.sleep(0.05)
        after_burst = len(results)
        service.add_hint(models.PairHint(origin="o0", seq=200, a="o0", b="o1", matches=good))
        service.add(landmarks[-1])  # a landmark waits for no quiet: built with the hint at once
        asked = loop.time()
        while len(results) < 3 and loop.time() < deadline:
            await asyncio.sleep(0.01)
        waited = loop.time() - asked
        stop.set()
        await run
        return during_burst, after_burst, int(waited < 3.0)

    during, after, prompt = asyncio.run(scenario())
    assert (during, after, prompt) == (1, 2, 1)


def test_once_landed_landmarks_that_trickle_in_are_built_once_after_them_in_flight_at_once() -> None:
    async def scenario() -> tuple[int, int, int, int]:
        landmarks = [descriptor(lm) for lm in strip_landmarks()]
        results: list[MapResult] = []
        service = MapService("o2", SWARM, MappingParams(), 0.01, 1.0, results.append,
                             hint_quiet_s=3.0, hint_wait_s=30.0)
        stop, run, deadline = await built_once(service, landmarks[:-12], results)
        loop = asyncio.get_running_loop()
        service.add(landmarks[-12])  # in flight: built at once
        while service.builds < 2 and loop.time() < deadline:
            await asyncio.sleep(0.01)
        in_flight = service.builds
        service.catch_up()
        for landmark in landmarks[-11:]:  # a landmark every 0.1 s: never 3 s of quiet until the last
            service.add(landmark)
            await asyncio.sleep(0.1)
        during_trickle = service.builds
        while (not results or results[-1].landmarks < len(landmarks)) and loop.time() < deadline:
            await asyncio.sleep(0.05)
        stop.set()
        await run
        return in_flight, during_trickle, service.builds, results[-1].landmarks

    in_flight, during, builds, held = asyncio.run(scenario())
    assert (in_flight, during) == (2, 2)
    assert builds == 3 and held == len(strip_landmarks())  # one build after the trickle, with every landmark


def eight_strips() -> list[models.LandmarkDescriptor]:
    """Eight origins over overlapping strips of one world: o0's search has seven pairs to go through."""
    windows = [(250.0 * k - 200.0, 250.0 * k + 200.0) for k in range(8)]
    return [descriptor(lm) for lm in strip_landmarks(8, windows, 800, (2000.0, 250.0))]


def test_catching_up_cancels_the_build_under_way_for_the_landmarks_that_came_during_it() -> None:
    async def scenario() -> tuple[int, list[int]]:
        landmarks = eight_strips()
        results: list[MapResult] = []
        service = MapService("o0", SWARM, MappingParams(), 0.01, 1.0, results.append)
        for landmark in landmarks[:-40]:
            service.add(landmark)
        stop = asyncio.Event()
        run = asyncio.create_task(service.run(stop, KEY))
        loop = asyncio.get_running_loop()
        deadline = loop.time() + BOUND_S
        while not (service.worker is not None and service.worker.cancel_possible) and loop.time() < deadline:
            await asyncio.sleep(0.001)  # the first batch is sent whole: its build is under way
        for landmark in landmarks[-40:]:
            service.add(landmark)
        service.catch_up()
        while (not results or results[-1].landmarks < len(landmarks)) and loop.time() < deadline:
            await asyncio.sleep(0.05)
        stop.set()
        await run
        return service.cancelled, [result.landmarks for result in results]

    cancelled, held = asyncio.run(scenario())
    assert cancelled == 1
    assert held[-1] == len(eight_strips()) and all(count == held[-1] for count in held)  # none built short


def test_once_landed_a_hint_that_comes_during_an_assembly_cancels_it_and_the_next_takes_it_in() -> None:
    """o0 holds every landmark and has built; landed, it assembles for the hints of a chain of pairs (six of
    them pairs it is not in, each verified over its whole block). The last hint, coming while that build
    runs, cancels it: the build after it has every hint, the map a worker fed everything at once builds."""
    landmarks = strip_landmarks(8, [(250.0 * k - 200.0, 250.0 * k + 200.0) for k in range(8)], 800, (2000.0, 250.0))
    hints = [models.PairHint(origin=f"o{k}", seq=1, a=f"o{k}", b=f"o{k + 1}",
                             matches=found_by(f"o{k}", landmarks, (f"o{k}", f"o{k + 1}"))) for k in range(7)]

    async def scenario() -> tuple[int, list[MapResult]]:
        results: list[MapResult] = []
        service = MapService("o0", SWARM, MappingParams(), 0.01, 1.0, results.append)
        stop, run, deadline = await built_once(service, [descriptor(lm) for lm in landmarks], results)
        service.catch_up()
        loop = asyncio.get_running_loop()
        for hint in hints[:-1]:
            service.add_hint(hint)
        while not (service.worker is not None and service.worker.cancel_possible) and loop.time() < deadline:
            await asyncio.sleep(0.001)  # the assembly's request is sent whole: it is under way
        service.add_hint(hints[-1])
        while (len(results) < 2 or service.busy) and loop.time() < deadline:
            await asyncio.sleep(0.05)
        stop.set()
        await run
        return service.cancelled, results

    cancelled, results = asyncio.run(scenario())
    assert cancelled == 1 and len(results) == 2  # the first build, then one assembly: the cancelled one none
    whole = MapBuilding(Setup("o0", MappingParams(), models.MAX_HINT_MATCHES)).build(
        [landmark_row(descriptor(lm)) for lm in landmarks], [to_map_hint(hint) for hint in hints])
    assert results[-1].digest == whole.digest
    assert len(results[-1].aligned) == 8


def test_hints_that_never_stop_cancel_at_most_max_hint_cancels_assemblies_in_a_row() -> None:
    landmarks = strip_landmarks(8, [(250.0 * k - 200.0, 250.0 * k + 200.0) for k in range(8)], 800, (2000.0, 250.0))
    chain = [(f"o{k}", f"o{k + 1}", found_by(f"o{k}", landmarks, (f"o{k}", f"o{k + 1}"))) for k in range(7)]

    async def scenario() -> tuple[int, int]:
        results: list[MapResult] = []
        service = MapService("o0", SWARM, MappingParams(), 0.01, 1.0, results.append,
                             hint_quiet_s=0.01, hint_wait_s=0.05)
        stop, run, deadline = await built_once(service, [descriptor(lm) for lm in landmarks], results)
        service.catch_up()
        loop = asyncio.get_running_loop()
        seq = 0
        while len(results) < 2 and loop.time() < deadline:  # a fresh claim of every pair every ms
            seq += 1
            for a, b, matches in chain:
                service.add_hint(models.PairHint(origin=a, seq=seq, a=a, b=b, matches=matches))
            await asyncio.sleep(0.001)
        stop.set()
        await run
        return len(results), service.cancelled

    built, cancelled = asyncio.run(scenario())
    assert built == 2 and 1 <= cancelled <= MAX_HINT_CANCELS


def test_a_batch_of_megabytes_crosses_to_the_worker_whole() -> None:
    rng = np.random.default_rng(5)
    rows = [("o0", seq, (float(x), float(y), 0.0), 0.5, "hsv888", rng.integers(0, 256, 512, dtype=np.uint8).tobytes())
            for seq, (x, y) in enumerate(rng.uniform(-500.0, 500.0, (6000, 2)))]

    async def scenario() -> MapResult:
        worker = MapWorker(Setup("o0", MappingParams(), models.MAX_HINT_MATCHES))
        try:
            return await asyncio.wait_for(worker.build(rows, []), BOUND_S)
        finally:
            await worker.close()

    result = asyncio.run(scenario())
    assert 6000 * 512 > 2 * PIPE_BYTES  # more than the pipe holds, sent in many slices
    assert result.landmarks == 6000 and result.rows is not None


def test_the_service_seals_a_new_snapshot_and_serves_the_sealed_one_while_the_map_is_unchanged() -> None:
    async def scenario() -> list[MapResult]:
        landmarks = [descriptor(lm) for lm in strip_landmarks()]
        good = found_by("o0", strip_landmarks(), ("o0", "o1"))
        results: list[MapResult] = []
        service = MapService("o2", SWARM, MappingParams(), 0.01, 1.0, results.append, hint_quiet_s=0.05)
        service.add_hint(models.PairHint(origin="o0", seq=100, a="o0", b="o1", matches=good))
        stop, run, deadline = await built_once(service, landmarks, results)
        service.add_hint(models.PairHint(origin="o0", seq=101, a="o0", b="o1", matches=good))  # the same claim
        loop = asyncio.get_running_loop()
        while len(results) < 2 and loop.time() < deadline:
            await asyncio.sleep(0.05)
        stop.set()
        await run
        return results

    first, again = asyncio.run(scenario())
    assert first.rows is None and again.rows is None  # the agent keeps the sealed bytes, not the rows
    assert first.snapshot is not None and again.snapshot is first.snapshot and again.digest == first.digest
    sealed = codec.decode(first.snapshot, KEY, swarm=SWARM, keyexpr=map_key(SWARM, "o2"))
    assert isinstance(sealed, models.GlobalMap) and sealed.map_hash == first.digest
    assert len(sealed.landmarks) == first.fused and set(sealed.frames) == set(first.aligned)
