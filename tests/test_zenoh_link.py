"""ZenohLink with real Zenoh sessions on tcp/127.0.0.1 (multicast off), in one process and across processes.

Payloads are real protocol envelopes (protocol.codec with a test swarm key), so the decode path and its
rejections are the agent's. Every wait is a bounded loop; every session is closed; child processes
are stopped by their PID.
"""
from __future__ import annotations

import asyncio
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import pytest
import zenoh

from agent_harness import free_port
from drone_agent.runtime.zenoh_config import build_config, loopback_settings
from drone_agent.runtime.zenoh_link import DRAIN_CHUNK, IncomingQuery, Received, ZenohLink
from protocol import codec
from protocol.batch import encode_batch
from protocol.keys import KeyKind, ParsedKey, agent_key, batch_key, digest_key, landmark_key, sync_key
from protocol.models import Digest, LandmarkDescriptor, SyncRequest

SWARM = "test"
KEY = b"k" * 32
OTHER_KEY = b"x" * 32


def decode(key: ParsedKey, payload: bytes) -> object:
    return codec.decode(payload, KEY, swarm=SWARM, keyexpr=key)


def descriptor(origin: str, seq: int) -> LandmarkDescriptor:
    return LandmarkDescriptor(
        origin=origin, seq=seq, captured_at=float(seq), position=(1.0, 2.0, 0.0), sigma=0.5,
        scheme="hsv888", histogram=bytes((seq + i) % 256 for i in range(512)), density=0.25,
        has_image=False,
    )


def encoded(origin: str, seq: int, key: bytes = KEY) -> bytes:
    return codec.encode(descriptor(origin, seq), key, swarm=SWARM)


class Recorder:
    """A LinkListener that keeps what it heard."""

    def __init__(self) -> None:
        self.landmarks: list[Received] = []
        self.digests: list[Received] = []
        self.peers: list[tuple[str, bool]] = []

    def landmark_received(self, received: Received) -> None:
        self.landmarks.append(received)

    def digest_received(self, received: Received) -> None:
        self.digests.append(received)

    def peer_changed(self, peer: str, alive: bool) -> None:
        self.peers.append((peer, alive))

    def alive(self) -> set[str]:
        state: dict[str, bool] = {}
        for peer, up in self.peers:
            state[peer] = up
        return {peer for peer, up in state.items() if up}


async def until(predicate: Callable[[], bool], attempts: int = 500) -> bool:
    """Poll `predicate` every 10 ms, at most `attempts` times (5 s by default)."""
    for _ in range(attempts):
        if predicate():
            return True
        await asyncio.sleep(0.01)
    return predicate()


def sync_server(agent: str, seqs: range) -> Callable[[IncomingQuery], list[tuple[str, bytes]]]:
    """A sync handler holding `agent`'s own descriptors for `seqs`; records who it served."""
    store = {seq: encoded(agent, seq) for seq in seqs}

    def handle(query: IncomingQuery) -> list[tuple[str, bytes]]:
        request = query.message
        assert isinstance(request, SyncRequest)
        handle.served += 1  # type: ignore[attr-defined]
        return [
            (landmark_key(SWARM, request.origin, seq), store[seq])
            for r in request.ranges for seq in range(r.first, r.last + 1) if seq in store
        ]

    handle.served = 0  # type: ignore[attr-defined]
    return handle


@contextmanager
def links(count: int) -> Iterator[list[tuple[ZenohLink, Recorder]]]:
    """`count` links in this process: the first listens, the others connect to it (gossip builds the mesh)."""
    ports = [free_port() for _ in range(count)]
    with ExitStack() as stack:
        out = []
        for index, port in enumerate(ports):
            recorder = Recorder()
            settings = loopback_settings(port, ports[:1] if index else ())
            link = ZenohLink(build_config(settings), SWARM, f"a{index}", decode, recorder)
            out.append((stack.enter_context(link), recorder))
        yield out


def test_a_put_reaches_the_peers_but_not_its_sender_and_bytes_are_counted_both_ways() -> None:
    async def main() -> None:
        with links(3) as [(a, ra), (b, rb), (c, rc)]:
            assert await until(lambda: ra.alive() == {"a1", "a2"} and rb.alive() == {"a0", "a2"})
            payload = encoded("a0", 7)
            a.put(landmark_key(SWARM, "a0", 7), payload)
            assert await until(lambda: len(rb.landmarks) == 1 and len(rc.landmarks) == 1)
            got = rb.landmarks[0]
            assert (got.key.agent, got.key.seq, got.payload) == ("a0", 7, payload)
            assert got.message == descriptor("a0", 7)
            a.put(digest_key(SWARM, "a0"), codec.encode(Digest(agent="a0", next_seq=8, held={"a0": 7}), KEY, swarm=SWARM))
            assert await until(lambda: len(rc.digests) == 1)
            assert rc.digests[0].message == Digest(agent="a0", next_seq=8, held={"a0": 7})
            await asyncio.sleep(0.2)
            assert ra.landmarks == [] and ra.digests == []
            sent, heard = a.traffic()[KeyKind.LANDMARK], b.traffic()[KeyKind.LANDMARK]
            assert (sent.msgs_out, sent.bytes_out) == (1, len(payload)) == (heard.msgs_in, heard.bytes_in)

    asyncio.run(main())


def test_a_directed_sync_get_is_answered_only_by_its_target() -> None:
    async def main() -> None:
        with links(3) as [(a, ra), (b, _), (c, _)]:
            serve_b, serve_c = sync_server("a1", range(10)), sync_server("a1", range(10))
            b.serve(KeyKind.SYNC, serve_b)
            c.serve(KeyKind.SYNC, serve_c)
            assert await until(lambda: ra.alive() == {"a1", "a2"})
            request = codec.encode(
                SyncRequest(requester="a0", origin="a1", ranges=({"first": 2, "last": 4}, {"first": 8, "last": 20})),
                KEY, swarm=SWARM,
            )
            replies: list[Received] = []
            for _ in range(20):  # the queryable's declaration may still be on its way: bounded retries
                replies = await a.fetch("a1", request, timeout=2.0)
                if replies:
                    break
                await asyncio.sleep(0.05)
            assert sorted(r.key.seq for r in replies if r.key.seq is not None) == [2, 3, 4, 8, 9]
            assert all(r.message == descriptor("a1", r.key.seq or 0) for r in replies)
            assert serve_b.served >= 1 and serve_c.served == 0  # type: ignore[attr-defined]
            assert a.traffic()[KeyKind.SYNC].bytes_in == sum(len(r.payload) for r in replies)
            assert b.traffic()[KeyKind.SYNC].msgs_out == 5

    asyncio.run(main())


def test_waiting_gets_hold_no_thread_so_worker_threads_stay_free() -> None:
    """More unanswered gets than the loop has worker threads: a to_thread call still runs while they wait."""
    async def main() -> None:
        server_port = free_port()
        held: list[zenoh.Query] = []
        with zenoh.open(build_config(loopback_settings(server_port, ()))) as session, ZenohLink(
            build_config(loopback_settings(free_port(), (server_port,))), SWARM, "a0", decode, Recorder()
        ) as link:
            queryable = session.declare_queryable(sync_key(SWARM, "a9"), held.append)
            workers = min(32, (os.cpu_count() or 1) + 4)  # asyncio's default executor
            gets: list[asyncio.Task[list[Received]]] = []
            for _ in range(20):  # the queryable's declaration may still be on its way: bounded retries
                gets = [asyncio.create_task(link.get(sync_key(SWARM, "a9"), b"?", timeout=10.0))
                        for _ in range(workers + 4)]
                if await until(lambda: len(held) == len(gets), attempts=50):
                    break
                held.clear()
                await asyncio.gather(*gets)
            assert len(held) == len(gets)
            assert await asyncio.to_thread(lambda: "a thread was free") == "a thread was free"
            assert not any(get.done() for get in gets)
            held.clear()  # a query ends when its last reference goes
            assert await until(lambda: all(get.done() for get in gets))
            assert all(get.result() == [] for get in gets)
            queryable.undeclare()

    asyncio.run(main())


def test_a_peer_that_goes_away_is_seen_by_liveliness() -> None:
    async def main() -> None:
        with links(2) as [(a, ra), (b, rb)]:
            assert await until(lambda: "a1" in ra.alive())
            b.close()
            assert await until(lambda: "a1" not in ra.alive())
            assert ("a1", False) in ra.peers

    asyncio.run(main())


def test_garbage_and_forged_payloads_are_counted_per_reason_and_peer_and_logged_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    async def main() -> None:
        port, ra, clock = free_port(), Recorder(), [1000.0]
        config = build_config(loopback_settings(port))
        with ZenohLink(config, SWARM, "a0", decode, ra, clock=lambda: clock[0]) as a:
            with zenoh.open(build_config(loopback_settings(free_port(), [port]))) as rogue:
                token = rogue.liveliness().declare_token(f"swarm/{SWARM}/alive/rogue")
                assert await until(lambda: "rogue" in ra.alive())
                for seq in range(20):
                    rogue.put(landmark_key(SWARM, "rogue", seq), b"\x00garbage" * seq)
                rogue.put(landmark_key(SWARM, "rogue", 99), encoded("rogue", 99, key=OTHER_KEY))
                rogue.put(landmark_key(SWARM, "rogue", 98), encoded("rogue", 97))
                rogue.put(digest_key(SWARM, "rogue"), b"\x93\x01\x02")
                rogue.put(f"swarm/{SWARM}/lm/rogue/not-a-seq", encoded("rogue", 1))
                rogue.put(landmark_key(SWARM, "rogue", 5000), encoded("rogue", 5000))
                assert await until(lambda: sum(a.rejections().values()) >= 24 and len(ra.landmarks) == 1)
                quiet = len(_warnings_about("rogue", caplog))
                clock[0] += 61.0  # a minute later the same peer's garbage is worth one more line
                rogue.put(landmark_key(SWARM, "rogue", 1), b"again")
                assert await until(lambda: sum(a.rejections().values()) >= 25)
                token.undeclare()
        reasons = a.rejections()
        assert reasons["bad_mac"] == 1 and reasons["key_mismatch"] == 1 and reasons["bad_key"] == 1
        assert reasons["malformed"] + reasons["too_large"] >= 20
        assert a.rejected_by_peer[("rogue", "bad_mac")] == 1
        assert [r.key.seq for r in ra.landmarks] == [5000]  # the one honest message got through
        assert quiet == 1
        assert len(_warnings_about("rogue", caplog)) == 2

    caplog.set_level(logging.WARNING, logger="drone_agent.runtime.zenoh_link")
    asyncio.run(main())


def test_a_batch_is_heard_as_its_records_and_a_bad_record_or_batch_lets_nothing_false_in() -> None:
    async def main() -> None:
        port, ra = free_port(), Recorder()
        with ZenohLink(build_config(loopback_settings(port)), SWARM, "a0", decode, ra) as a:
            with zenoh.open(build_config(loopback_settings(free_port(), [port]))) as peer:
                token = peer.liveliness().declare_token(f"swarm/{SWARM}/alive/a1")
                assert await until(lambda: "a1" in ra.alive())
                good = encode_batch([(3, encoded("a1", 3)), (4, encoded("a1", 4)), (9, encoded("a1", 9))])
                peer.put(batch_key(SWARM, "a1", 3), good)
                assert await until(lambda: len(ra.landmarks) == 3)
                # a forged record and one of another origin among good ones; a torn batch; a key that lies
                mixed = encode_batch([(10, encoded("a1", 10, key=OTHER_KEY)), (11, encoded("a2", 11)),
                                      (12, encoded("a1", 12))])
                peer.put(batch_key(SWARM, "a1", 10), mixed)
                peer.put(batch_key(SWARM, "a1", 20), good[:-7])
                peer.put(batch_key(SWARM, "a1", 30), good)
                assert await until(lambda: sum(a.rejections().values()) >= 4)
                token.undeclare()
        assert [(r.key.kind, r.key.agent, r.key.seq) for r in ra.landmarks] == [
            (KeyKind.LANDMARK, "a1", 3), (KeyKind.LANDMARK, "a1", 4), (KeyKind.LANDMARK, "a1", 9),
            (KeyKind.LANDMARK, "a1", 12)]
        assert [r.message for r in ra.landmarks] == [descriptor("a1", seq) for seq in (3, 4, 9, 12)]
        assert a.rejections() == {"bad_mac": 1, "key_mismatch": 2, "malformed": 1}
        heard = a.traffic()[KeyKind.BATCH]
        assert (heard.msgs_in, heard.bytes_in) == (4, 3 * len(good) - 7 + len(mixed))

    asyncio.run(main())


def _warnings_about(peer: str, caplog: pytest.LogCaptureFixture) -> list[logging.LogRecord]:
    return [r for r in caplog.records if f"peer={peer} " in r.getMessage()]


def test_a_burst_of_samples_wakes_the_loop_once_per_batch_not_once_per_sample() -> None:
    async def main() -> None:
        with links(2) as [(a, _), (b, rb)]:
            assert await until(lambda: len(rb.peers) >= 1)
            payloads = [encoded("a0", seq) for seq in range(300)]
            for seq, payload in enumerate(payloads):
                a.put(landmark_key(SWARM, "a0", seq), payload)
            assert await until(lambda: len(rb.landmarks) == 300)
            assert [r.key.seq for r in rb.landmarks] == list(range(300))
            assert b.wakeups < 300

    asyncio.run(main())


def test_a_burst_is_handled_a_slice_per_turn_of_the_loop_so_a_camera_frame_is_not_held_back() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        with links(2) as [(a, _), (b, rb)]:
            assert await until(lambda: len(rb.peers) >= 1)
            handled_by_turn: list[int] = []

            def turn() -> None:  # runs once per turn of the loop, like any other ready callback
                handled_by_turn.append(len(rb.landmarks))
                if len(rb.landmarks) < 300:
                    loop.call_soon(turn)

            for seq in range(300):
                a.put(landmark_key(SWARM, "a0", seq), encoded("a0", seq))
            loop.call_soon(turn)
            assert await until(lambda: len(rb.landmarks) == 300)
            assert [r.key.seq for r in rb.landmarks] == list(range(300))
            per_turn = [later - earlier for earlier, later in zip(handled_by_turn, handled_by_turn[1:])]
            assert b.wakeups < 300 and max(per_turn) <= DRAIN_CHUNK
            assert sum(1 for n in per_turn if n == DRAIN_CHUNK) >= 2  # the burst really came in slices

    asyncio.run(main())


def test_a_query_is_answered_before_the_samples_queued_ahead_of_it() -> None:
    async def main() -> None:
        with links(2) as [(a, _), (b, rb)]:
            assert await until(lambda: len(rb.peers) >= 1)
            handled_before: list[int] = []

            def status(query: IncomingQuery) -> list[tuple[str, bytes]]:
                handled_before.append(len(rb.landmarks))
                return []

            b.serve(KeyKind.STATUS, status)
            await asyncio.sleep(0.5)  # the queryable's declaration reaches a
            for seq in range(300):
                a.put(landmark_key(SWARM, "a0", seq), encoded("a0", seq))
            time.sleep(1.0)  # b's loop is busy (blocked): the burst waits in its inbox
            a._require_session().get(agent_key(SWARM, KeyKind.STATUS, "a1"), timeout=10.0)
            time.sleep(1.0)  # and the query behind it
            assert await until(lambda: bool(handled_before) and len(rb.landmarks) == 300)
            assert handled_before[0] < DRAIN_CHUNK, handled_before  # not after the 300 samples

    asyncio.run(main())


def test_our_own_misuse_raises() -> None:
    async def main() -> None:
        with links(1) as [(a, _)]:
            with pytest.raises(ValueError):
                a.serve(KeyKind.DIGEST, lambda q: [])
            a.serve(KeyKind.STATUS, lambda q: [])
            with pytest.raises(ValueError):
                a.serve(KeyKind.STATUS, lambda q: [])
        with pytest.raises(RuntimeError):
            a.put(landmark_key(SWARM, "a0", 1), b"x")

    asyncio.run(main())


# --- across processes -------------------------------------------------------------------------

CHILD_LANDMARKS = 5


def _child(agent: str, listen: int, connect: int) -> None:
    """A peer in its own process: serve sync for its own landmarks, put them once the parent is up."""

    async def main() -> None:
        recorder = Recorder()
        settings = loopback_settings(listen, [connect])
        with ZenohLink(build_config(settings), SWARM, agent, decode, recorder) as link:
            link.serve(KeyKind.SYNC, sync_server(agent, range(CHILD_LANDMARKS)))
            if not await until(lambda: "parent" in recorder.alive(), attempts=2000):
                return
            for seq in range(CHILD_LANDMARKS):
                link.put(landmark_key(SWARM, agent, seq), encoded(agent, seq))
            print("ready", flush=True)
            await until(lambda: "parent" not in recorder.alive(), attempts=3000)

    asyncio.run(main())


@contextmanager
def child_process(agent: str, connect: int) -> Iterator[subprocess.Popen[str]]:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    command = [sys.executable, __file__, agent, str(free_port()), str(connect)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, env=env)
    try:
        yield process
    finally:
        if process.poll() is None:
            os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=10)
        if process.stdout is not None:
            process.stdout.close()


def test_peers_in_separate_processes_put_answer_directed_syncs_and_vanish_on_sigkill() -> None:
    async def main() -> None:
        port = free_port()
        recorder = Recorder()
        with ZenohLink(build_config(loopback_settings(port)), SWARM, "parent", decode, recorder) as link:
            with child_process("c1", port) as first, child_process("c2", port) as second:
                assert await until(lambda: recorder.alive() == {"c1", "c2"}, attempts=3000)
                assert await until(lambda: len(recorder.landmarks) == 2 * CHILD_LANDMARKS, attempts=1000)
                assert {(r.key.agent, r.key.seq) for r in recorder.landmarks} == {
                    (c, s) for c in ("c1", "c2") for s in range(CHILD_LANDMARKS)
                }
                request = codec.encode(
                    SyncRequest(requester="parent", origin="c2", ranges=({"first": 0, "last": 99},)),
                    KEY, swarm=SWARM,
                )
                replies = await link.fetch("c2", request, timeout=2.0)
                assert sorted((r.key.agent, r.key.seq) for r in replies) == [("c2", s) for s in range(5)]
                # c1 holds none of c2's landmarks: asked for them, it answers with nothing.
                assert await link.fetch("c1", request, timeout=2.0) == []
                os.kill(first.pid, signal.SIGKILL)
                assert await until(lambda: recorder.alive() == {"c2"}, attempts=1000)
                assert second.poll() is None

    asyncio.run(main())


if __name__ == "__main__":
    _child(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))


def test_a_querier_refusing_replies_on_other_keys_is_counted_and_the_batch_goes_on() -> None:
    """A plain `zenoh get` on sync/<agent> (no accept_replies=ANY) cannot take replies on lm/ keys."""

    async def main() -> None:
        with links(2) as [(a, ra), (b, rb)]:
            b.serve(KeyKind.SYNC, sync_server("a1", range(3)))
            assert await until(lambda: ra.alive() == {"a1"} and rb.alive() == {"a0"})
            request = codec.encode(SyncRequest(requester="a0", origin="a1", ranges=({"first": 0, "last": 2},)),
                                   KEY, swarm=SWARM)
            session = a._require_session()
            replies: list[object] = []
            for _ in range(20):  # bounded: the queryable's declaration may still be on its way
                replies = await asyncio.to_thread(
                    lambda: [r for r in session.get(sync_key(SWARM, "a1"), payload=request, timeout=1.0) if r.ok])
                if b.rejected["reply_refused"]:
                    break
            assert replies == [] and b.rejected["reply_refused"] >= 1
            a.put(landmark_key(SWARM, "a0", 7), encoded("a0", 7))
            assert await until(lambda: any(r.key.seq == 7 for r in rb.landmarks))

    asyncio.run(main())
