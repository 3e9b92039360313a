"""Runs a pure GossipCore over a ZenohLink on the asyncio loop: the core's one timer, its actions sent.

The aioquic-style adapter: inputs from the link (landmarks, digests, liveliness, sync queries) become
core calls with `now = loop.time()`; Publish / SendDigest / Fetch become puts and directed gets (the
records published in one turn of the loop go out as one batch, protocol/batch.py); the core's
`get_timer()` is kept armed as one loop timer. New landmarks are handed to the agent.
"""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable

from drone_agent.gossip import Fetch, GossipCore, Publish, SendDigest
from drone_agent.runtime.zenoh_link import IncomingQuery, Received, ZenohLink
from protocol.batch import MAX_RECORDS, encode_batch
from protocol.keys import KeyKind, batch_key, digest_key, landmark_key
from protocol.models import Digest, LandmarkDescriptor, Message, PairHint, SeqRange, SyncRequest

LOG = logging.getLogger(__name__)
Encoder = Callable[[Message], bytes]
# A batch's records fit in one 8 KiB Zenoh batch (LEAN_TRANSPORT), so a put is never fragmented;
# a commit group is ~5 records of ~600 B.
BATCH_BYTES = 7 * 1024


class GossipDriver:
    """The link's listener and the core's caller; `on_new_landmark` hears each landmark once."""

    def __init__(
        self,
        core: GossipCore,
        swarm: str,
        encode: Encoder,
        on_new_landmark: Callable[[Received], None],
        query_timeout: float = 2.0,
    ) -> None:
        self.core = core
        self._swarm = swarm
        self._encode = encode
        self._on_new_landmark = on_new_landmark
        self._query_timeout = query_timeout
        self._link: ZenohLink | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at: float | None = None
        self._fetches: set[asyncio.Task[None]] = set()
        self._kick_scheduled = False

    def attach(self, link: ZenohLink) -> None:
        """Start driving: serve sync queries on `link` and arm the core's timer (inside the loop)."""
        self._loop = asyncio.get_running_loop()
        self._link = link
        link.serve(KeyKind.SYNC, self._serve_sync)
        self._kick()

    def stop(self) -> None:
        """Cancel the timer and any fetch in flight (before the link closes)."""
        if self._timer is not None:
            self._timer.cancel()
        for task in self._fetches:
            task.cancel()
        self._link = None

    def add_local(self, seq: int, payload: bytes) -> None:
        """Our own landmark, already committed to state: hold it, and publish it with the others added
        in this turn of the loop (a commit group), as one batch."""
        self.core.add_local(seq, payload, self._now())
        self._kick_soon()

    # --- LinkListener -------------------------------------------------------------------------

    def landmark_received(self, received: Received) -> None:
        self._take_landmark(received)
        self._kick_soon()

    def digest_received(self, received: Received) -> None:
        digest = received.message
        if isinstance(digest, Digest):
            self.core.receive_digest(digest.agent, digest.held, self._now())
            self._kick_soon()

    def peer_changed(self, peer: str, alive: bool) -> None:
        if alive:
            self.core.peer_up(peer, self._now())
        else:
            self.core.peer_down(peer, self._now())
        self._kick()

    # --- the core's side ----------------------------------------------------------------------

    @staticmethod
    def _now() -> float:
        return asyncio.get_running_loop().time()

    def _take_landmark(self, received: Received, *, fetched: bool = False) -> None:
        key = received.key
        if not isinstance(received.message, (LandmarkDescriptor, PairHint)) or key.seq is None:
            return
        if self.core.receive_landmark(key.agent, key.seq, received.payload, self._now(), fetched=fetched):
            self._on_new_landmark(received)

    def _serve_sync(self, query: IncomingQuery) -> list[tuple[str, bytes]]:
        request = query.message
        if not isinstance(request, SyncRequest):
            return []
        ranges = [(r.first, r.last) for r in request.ranges]
        return [
            (landmark_key(self._swarm, request.origin, seq), payload)
            for seq, payload in self.core.serve_sync(request.origin, ranges)
        ]

    def _kick_soon(self) -> None:
        """Kick once this turn of the loop is over: a drained batch of records costs one kick, not one each."""
        if not self._kick_scheduled and self._loop is not None:
            self._kick_scheduled = True
            self._loop.call_soon(self._scheduled_kick)

    def _scheduled_kick(self) -> None:
        self._kick_scheduled = False
        self._kick()

    def _kick(self) -> None:
        """Send what the core wants sent, then keep its one timer armed."""
        link = self._link
        if link is None or self._loop is None:
            return
        records: list[Publish] = []
        while (action := self.core.next_action()) is not None:
            if isinstance(action, Publish):
                records.append(action)
                continue
            self._publish(link, records)  # in order: a digest never runs ahead of the records it counts
            records = []
            if isinstance(action, SendDigest):
                own = action.version_vector.get(self.core.agent_id, -1)
                digest = Digest(agent=self.core.agent_id, next_seq=own + 1, held=action.version_vector)
                link.put(digest_key(self._swarm, self.core.agent_id), self._encode(digest))
            else:
                task = self._loop.create_task(self._fetch(link, action))
                self._fetches.add(task)
                task.add_done_callback(self._fetches.discard)
        self._publish(link, records)
        self._arm(self.core.get_timer())

    def _publish(self, link: ZenohLink, records: list[Publish]) -> None:
        """Put our records: one alone on its lm key, several as batches that each fit one Zenoh batch."""
        for group in _batches(records):
            if len(group) == 1:
                link.put(landmark_key(self._swarm, group[0].origin, group[0].seq), group[0].payload)
            else:
                link.put(batch_key(self._swarm, group[0].origin, group[0].seq),
                         encode_batch([(publish.seq, publish.payload) for publish in group]))

    def _arm(self, when: float | None) -> None:
        if when == self._timer_at or self._loop is None:
            return
        if self._timer is not None:
            self._timer.cancel()
        self._timer_at = when
        self._timer = None if when is None else self._loop.call_at(when, self._on_timer)

    def _on_timer(self) -> None:
        self._timer = self._timer_at = None
        self.core.handle_timer(self._now())
        self._kick()

    async def _fetch(self, link: ZenohLink, fetch: Fetch) -> None:
        ranges = tuple(SeqRange(first=lo, last=hi) for lo, hi in fetch.ranges)
        request = SyncRequest(requester=self.core.agent_id, origin=fetch.origin, ranges=ranges)
        try:
            replies = await link.fetch(fetch.peer, self._encode(request), self._query_timeout)
        except RuntimeError as error:  # the link closed under us: the core's timeout retries elsewhere
            LOG.info("fetch from %s for %s ended early: %s", fetch.peer, fetch.origin, error)
            return
        for received in replies:
            self._take_landmark(received, fetched=True)
        self.core.fetch_finished(fetch.peer, fetch.origin, self._now())
        self._kick()


def _batches(records: list[Publish]) -> list[list[Publish]]:
    """Our records (one origin, in seq order) in runs of at most MAX_RECORDS and BATCH_BYTES of payload."""
    groups: list[list[Publish]] = []
    size = 0
    for publish in records:
        if not groups or len(groups[-1]) >= MAX_RECORDS or size + len(publish.payload) > BATCH_BYTES:
            groups.append([])
            size = 0
        groups[-1].append(publish)
        size += len(publish.payload)
    return groups
