"""GossipCore + GossipDriver + ZenohLink over real Zenoh on 127.0.0.1: a late joiner and a restarted
agent catch up through Trickle digests and directed sync gets, with real protocol envelopes."""
from __future__ import annotations

import asyncio
import random
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

from drone_agent.gossip import GossipConfig, GossipCore, TrickleParams
from drone_agent.runtime.gossip_driver import BATCH_BYTES, GossipDriver
from drone_agent.runtime.zenoh_config import build_config, loopback_settings
from drone_agent.runtime.zenoh_link import Received, ZenohLink
from protocol import codec
from protocol.keys import KeyKind
from protocol.models import LandmarkDescriptor, Message
from test_zenoh_link import KEY, SWARM, decode, encoded, free_port

FAST = GossipConfig(trickle=TrickleParams(imin=0.2, imax=1.6, k=1), fetch_timeout=1.5)


def encode(message: Message) -> bytes:
    return codec.encode(message, KEY, swarm=SWARM)


class Agent:
    """Just enough of an agent: a core, its driver and its link; new landmarks kept in a dict (its 'state')."""

    def __init__(self, name: str, port: int, seed_port: int | None, held: dict[tuple[str, int], bytes]) -> None:
        self.name = name
        self.state = dict(held)
        core = GossipCore(name, random.Random(name), asyncio.get_running_loop().time(), FAST)
        for (origin, seq), payload in sorted(held.items()):
            core.restore(origin, seq, payload)
        self.driver = GossipDriver(core, SWARM, encode, self._keep, query_timeout=1.0)
        settings = loopback_settings(port, [] if seed_port is None else [seed_port])
        self.link = ZenohLink(build_config(settings), SWARM, name, decode, self.driver)

    def _keep(self, received: Received) -> None:
        assert isinstance(received.message, LandmarkDescriptor)
        self.state[(received.key.agent, received.key.seq or 0)] = received.payload

    def __enter__(self) -> "Agent":
        self.link.open()
        self.driver.attach(self.link)
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.driver.stop()
        self.link.close()

    def make(self, seq: int) -> None:
        payload = encoded(self.name, seq)
        self.state[(self.name, seq)] = payload  # committed first, then published
        self.driver.add_local(seq, payload)


def puts(agent: Agent) -> int:
    """Landmark puts, alone or in batches."""
    traffic = agent.link.traffic()
    return traffic[KeyKind.LANDMARK].msgs_out + traffic[KeyKind.BATCH].msgs_out


async def until(predicate: Callable[[], bool], attempts: int = 1000) -> bool:
    for _ in range(attempts):  # at most 10 s
        if predicate():
            return True
        await asyncio.sleep(0.01)
    return predicate()


@asynccontextmanager
async def two_peers() -> AsyncIterator[tuple[int, Agent, Agent]]:
    """g0 (on the seed port) and g1 (connected to it), once each has heard of the other; and the seed."""
    seed = free_port()
    with Agent("g0", seed, None, {}) as g0, Agent("g1", free_port(), seed, {}) as g1:
        assert await until(lambda: "g1" in g0.driver.core.peers and "g0" in g1.driver.core.peers)
        yield seed, g0, g1


def test_a_late_joiner_and_a_restarted_agent_catch_up_through_digests_and_directed_syncs() -> None:
    async def main() -> None:
        async with two_peers() as (seed, g0, g1):
            for seq in range(4):
                g0.make(seq)
                g1.make(seq)
            assert await until(lambda: len(g0.state) == len(g1.state) == 8)
            puts_before = puts(g0)
            with Agent("g2", free_port(), seed, {}) as g2:
                assert await until(lambda: g2.state == g0.state)
                assert g2.link.traffic()[KeyKind.SYNC].bytes_in >= sum(len(p) for p in g0.state.values())
                assert puts(g0) == puts_before  # nothing re-put
                kept = dict(g2.state)
            for seq in range(4, 6):
                g0.make(seq)  # made while g2 is down
            with Agent("g2", free_port(), seed, kept) as again:
                assert await until(lambda: again.state == g0.state == g1.state)
                assert again.driver.core.counters["in.landmark"] == 2  # only what it missed
                assert again.driver.core.version_vector() == {"g0": 5, "g1": 3}

    asyncio.run(main())


def test_records_made_in_one_turn_go_out_as_batches_and_a_lone_record_on_its_own_key() -> None:
    async def main() -> None:
        async with two_peers() as (_, g0, g1):
            for seq in range(5):
                g0.make(seq)
            assert await until(lambda: len(g1.state) == 5)
            sent = g0.link.traffic()
            assert (sent[KeyKind.BATCH].msgs_out, sent[KeyKind.LANDMARK].msgs_out) == (1, 0)
            g0.make(5)
            assert await until(lambda: len(g1.state) == 6)
            sent = g0.link.traffic()
            assert (sent[KeyKind.BATCH].msgs_out, sent[KeyKind.LANDMARK].msgs_out) == (1, 1)
            for seq in range(6, 36):  # 30 records of 592 B: 12 fit in one 7 KiB batch
                g0.make(seq)
            assert await until(lambda: len(g1.state) == 36)
            assert g1.state == g0.state
            sent = g0.link.traffic()
            assert sent[KeyKind.BATCH].msgs_out == 1 + 3
            assert sent[KeyKind.BATCH].bytes_out < 4 * (BATCH_BYTES + 256)
            assert g1.driver.core.counters["in.landmark"] == 36

    asyncio.run(main())
