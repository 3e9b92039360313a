"""An in-memory swarm of GossipCores on a fake clock: latency, loss, crashes and partitions, all seeded.

It moves the cores' events the way a Zenoh peer mesh would (a put reaches every connected live peer
over a FIFO link, a Fetch is a get answered by one peer) and counts the bytes each kind moves, so
tests and tools/bench_gossip.py can compare the total with the minimum: every descriptor once to
every drone. Pure: no I/O, no wall clock.
"""
from __future__ import annotations

import heapq
import itertools
import random
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from drone_agent.gossip.actions import Fetch, Publish, SendDigest
from drone_agent.gossip.core import GossipConfig, GossipCore
from protocol import codec
from protocol.models import Digest, SeqRange, SyncRequest

# Sizes are those of the real envelopes (protocol/codec.py), signed with a throw-away key.
_SIZE_SWARM = "alpha"
_SIZE_KEY = bytes(32)


def digest_wire_bytes(agent: str, version_vector: dict[str, int]) -> int:
    """Bytes of the Digest envelope an agent puts for this version vector."""
    digest = Digest(agent=agent, next_seq=version_vector.get(agent, -1) + 1, held=version_vector)
    return len(codec.encode(digest, _SIZE_KEY, swarm=_SIZE_SWARM))


def fetch_wire_bytes(agent: str, fetch: Fetch) -> int:
    """Bytes of the SyncRequest envelope a Fetch becomes (replies are the descriptors, byte for byte)."""
    ranges = tuple(SeqRange(first=lo, last=hi) for lo, hi in fetch.ranges)
    request = SyncRequest(requester=agent, origin=fetch.origin, ranges=ranges)
    return len(codec.encode(request, _SIZE_KEY, swarm=_SIZE_SWARM))


@dataclass(frozen=True, slots=True)
class LinkModel:
    """Per directed link: a fixed latency drawn in [latency_min, latency_max] (so links are FIFO)."""

    latency_min: float = 0.002
    latency_max: float = 0.030
    publish_loss: float = 0.0
    liveliness_delay: float = 0.005
    query_timeout: float = 2.0


@dataclass(slots=True)
class _Node:
    core: GossipCore
    incarnation: int
    timer_at: float | None = None


@dataclass(slots=True)
class Traffic:
    """Bytes and messages delivered (or attempted, for lost publishes) per kind."""

    bytes: Counter[str] = field(default_factory=Counter)
    messages: Counter[str] = field(default_factory=Counter)

    def add(self, kind: str, size: int) -> None:
        self.bytes[kind] += size
        self.messages[kind] += 1

    @property
    def total_bytes(self) -> int:
        return sum(self.bytes.values())


class MemoryNetwork:
    """Discrete-event simulation of a gossiping swarm; `run_until(t)` advances the fake clock."""

    def __init__(
        self,
        rng: random.Random,
        link: LinkModel | None = None,
        config: GossipConfig | None = None,
        digest_bytes: Callable[[str, dict[str, int]], int] = digest_wire_bytes,
    ) -> None:
        self.now = 0.0
        self.traffic = Traffic()
        self._rng = rng
        self._link = link or LinkModel()
        self._config = config or GossipConfig()
        self._digest_bytes = digest_bytes
        self._nodes: dict[str, _Node] = {}
        self._latency: dict[tuple[str, str], float] = {}
        self._group: dict[str, int] = {}
        self._queue: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()
        self._incarnations = itertools.count()

    # --- the swarm ----------------------------------------------------------------------------

    def join(self, agent: str, held: Iterable[tuple[str, int, bytes]] = ()) -> GossipCore:
        """Start an agent now (a restart passes what its state file held); peers see it via liveliness."""
        if agent in self._nodes:
            raise ValueError(f"{agent} is already running")
        core = GossipCore(agent, random.Random(self._rng.random()), self.now, self._config)
        for origin, seq, payload in held:
            core.restore(origin, seq, payload)
        self._nodes[agent] = _Node(core, next(self._incarnations))
        self._group.setdefault(agent, 0)
        for peer in self._reachable_from(agent):
            self._liveliness(peer, agent, up=True)
            self._liveliness(agent, peer, up=True)
        self._poke(agent)
        return core

    def crash(self, agent: str) -> list[tuple[str, int, bytes]]:
        """Kill an agent; returns what it held (its state file) for a later `join`."""
        node = self._nodes.pop(agent)
        for peer in self._reachable_from(agent):
            self._liveliness(peer, agent, up=False)
        return [(o, s, node.core.payload(o, s) or b"") for o, s in sorted(node.core.held_keys())]

    def partition(self, groups: Iterable[Iterable[str]]) -> None:
        """Cut the swarm: agents in different groups stop hearing each other (liveliness says so)."""
        self._regroup({agent: index for index, group in enumerate(groups) for agent in group})

    def heal(self) -> None:
        self._regroup({agent: 0 for agent in self._group})

    def cores(self) -> dict[str, GossipCore]:
        return {agent: node.core for agent, node in self._nodes.items()}

    def add_local_at(self, when: float, agent: str, seq: int, payload: bytes) -> None:
        """Schedule an agent's own new landmark (skipped if the agent is down then)."""

        def produce() -> None:
            node = self._nodes.get(agent)
            if node is not None and not node.core.holds(agent, seq):
                node.core.add_local(seq, payload, self.now)
                self._poke(agent)

        self._schedule(when, produce)

    def minimum_bytes(self) -> int:
        """Every descriptor held once delivered to every running agent other than its origin."""
        total = 0
        for agent, node in self._nodes.items():
            for origin, seq in node.core.held_keys():
                if origin != agent:
                    total += len(node.core.payload(origin, seq) or b"")
        return total

    def converged(self) -> bool:
        """All running agents hold the same set."""
        sets = {frozenset(node.core.held_keys()) for node in self._nodes.values()}
        return len(sets) <= 1

    # --- the clock ----------------------------------------------------------------------------

    def run_until(self, end: float) -> None:
        """Process every event due up to `end`, in time order (ties in scheduling order)."""
        while self._queue and self._queue[0][0] <= end:
            when, _, event = heapq.heappop(self._queue)
            self.now = max(self.now, when)
            event()
        self.now = max(self.now, end)

    def run_until_converged(self, deadline: float, step: float = 0.5) -> float | None:
        """Advance in `step`s until all agents hold the same set and no fetch is owed; None if never."""
        while self.now < deadline:
            self.run_until(min(self.now + step, deadline))
            if self.converged() and self._quiet():
                return self.now
        return None

    def _quiet(self) -> bool:
        return all(core.fetches_in_flight == 0 for core in self.cores().values())

    def _schedule(self, when: float, event: Callable[[], None]) -> None:
        heapq.heappush(self._queue, (when, next(self._order), event))

    # --- moving events ------------------------------------------------------------------------

    def _connected(self, a: str, b: str) -> bool:
        return a != b and a in self._nodes and b in self._nodes and self._group[a] == self._group[b]

    def _reachable_from(self, agent: str) -> list[str]:
        return sorted(peer for peer in self._nodes if self._connected(agent, peer))

    def _delay(self, src: str, dst: str) -> float:
        key = (src, dst)
        if key not in self._latency:
            self._latency[key] = self._rng.uniform(self._link.latency_min, self._link.latency_max)
        return self._latency[key]

    def _deliver(self, src: str, dst: str, delay: float, action: Callable[[GossipCore], None]) -> None:
        """Run `action` on dst's core after `delay`, if dst is the same incarnation and still reachable."""
        incarnation = self._nodes[dst].incarnation

        def arrive() -> None:
            node = self._nodes.get(dst)
            if node is None or node.incarnation != incarnation or not self._connected(src, dst):
                return
            action(node.core)
            self._poke(dst)

        self._schedule(self.now + delay, arrive)

    def _liveliness(self, observer: str, subject: str, up: bool) -> None:
        incarnation = self._nodes[observer].incarnation

        def notice() -> None:
            node = self._nodes.get(observer)
            if node is None or node.incarnation != incarnation:
                return
            if up:
                node.core.peer_up(subject, self.now)
            else:
                node.core.peer_down(subject, self.now)
            self._poke(observer)

        self._schedule(self.now + self._link.liveliness_delay, notice)

    def _regroup(self, groups: dict[str, int]) -> None:
        before = {agent: set(self._reachable_from(agent)) for agent in self._nodes}
        self._group.update(groups)
        for agent in sorted(self._nodes):
            after = set(self._reachable_from(agent))
            for peer in sorted(before[agent] - after):
                self._liveliness(agent, peer, up=False)
            for peer in sorted(after - before[agent]):
                self._liveliness(agent, peer, up=True)

    def _poke(self, agent: str) -> None:
        """Send what the agent's core wants sent, and (re)arm its one timer."""
        node = self._nodes[agent]
        while (action := node.core.next_action()) is not None:
            if isinstance(action, Publish):
                self._send_publish(agent, action)
            elif isinstance(action, SendDigest):
                self._send_digest(agent, action)
            else:
                self._send_fetch(agent, action)
        when = node.core.get_timer()
        if when is not None and when != node.timer_at:
            node.timer_at = when
            incarnation = node.incarnation

            def fire() -> None:
                current = self._nodes.get(agent)
                if current is None or current.incarnation != incarnation or current.timer_at != when:
                    return
                current.timer_at = None
                current.core.handle_timer(self.now)
                self._poke(agent)

            self._schedule(max(when, self.now), fire)

    def _send_publish(self, src: str, publish: Publish) -> None:
        def receive(core: GossipCore) -> None:
            core.receive_landmark(publish.origin, publish.seq, publish.payload, self.now)

        for peer in self._reachable_from(src):
            self.traffic.add("publish", len(publish.payload))
            if self._rng.random() >= self._link.publish_loss:
                self._deliver(src, peer, self._delay(src, peer), receive)

    def _send_digest(self, src: str, digest: SendDigest) -> None:
        def receive(core: GossipCore) -> None:
            core.receive_digest(src, digest.version_vector, self.now)

        size = self._digest_bytes(src, digest.version_vector)
        for peer in self._reachable_from(src):
            self.traffic.add("digest", size)
            self._deliver(src, peer, self._delay(src, peer), receive)

    def _send_fetch(self, src: str, fetch: Fetch) -> None:
        """A get on the peer's sync queryable: replies come back over the link, then the get ends."""
        self.traffic.add("fetch", fetch_wire_bytes(src, fetch))

        def finished(core: GossipCore) -> None:
            core.fetch_finished(fetch.peer, fetch.origin, self.now)

        if not self._connected(src, fetch.peer):
            self._after_timeout(src, finished)
            return

        def serve(server: GossipCore) -> None:
            items = server.serve_sync(fetch.origin, fetch.ranges)
            for _, payload in items:
                self.traffic.add("fetch_reply", len(payload))

            def receive(core: GossipCore) -> None:
                for seq, payload in items:
                    core.receive_landmark(fetch.origin, seq, payload, self.now, fetched=True)
                finished(core)

            self._deliver(fetch.peer, src, self._delay(fetch.peer, src), receive)

        self._deliver(src, fetch.peer, self._delay(src, fetch.peer), serve)

    def _after_timeout(self, agent: str, action: Callable[[GossipCore], None]) -> None:
        incarnation = self._nodes[agent].incarnation

        def expire() -> None:
            node = self._nodes.get(agent)
            if node is not None and node.incarnation == incarnation:
                action(node.core)
                self._poke(agent)

        self._schedule(self.now + self._link.query_timeout, expire)
