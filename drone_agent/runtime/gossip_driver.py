"""Runs a pure GossipCore over a ZenohLink on the asyncio loop: the core's one timer, its actions sent.

The aioquic-style adapter: inputs from the link (landmarks, digests, liveliness, sync queries) become
core calls with `now = loop.time()`; Publish / SendDigest / Fetch become puts and directed gets;
the core's `get_timer()` is kept armed as one loop timer. New landmarks are handed to the agent.
"""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable

from drone_agent.gossip import Fetch, GossipCore, Publish, SendDigest
from drone_agent.runtime.zenoh_link import IncomingQuery, Received, ZenohLink
from protocol.keys import KeyKind, digest_key, landmark_key
from protocol.models import Digest, LandmarkDescriptor, Message, PairHint, SeqRange, SyncRequest

LOG = logging.getLogger(__name__)
Encoder = Callable[[Message], bytes]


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
        """Our own landmark, already committed to state: hold and publish it."""
        self.core.add_local(seq, payload, self._now())
        self._kick()

    # --- LinkListener -------------------------------------------------------------------------

    def landmark_received(self, received: Received) -> None:
        self._take_landmark(received)
        self._kick()

    def digest_received(self, received: Received) -> None:
        digest = received.message
        if isinstance(digest, Digest):
            self.core.receive_digest(digest.agent, digest.held, self._now())
            self._kick()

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

    def _take_landmark(self, received: Received) -> None:
        key = received.key
        if not isinstance(received.message, (LandmarkDescriptor, PairHint)) or key.seq is None:
            return
        if self.core.receive_landmark(key.agent, key.seq, received.payload, self._now()):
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

    def _kick(self) -> None:
        """Send what the core wants sent, then keep its one timer armed."""
        link = self._link
        if link is None or self._loop is None:
            return
        while (action := self.core.next_action()) is not None:
            if isinstance(action, Publish):
                link.put(landmark_key(self._swarm, action.origin, action.seq), action.payload)
            elif isinstance(action, SendDigest):
                own = action.version_vector.get(self.core.agent_id, -1)
                digest = Digest(agent=self.core.agent_id, next_seq=own + 1, held=action.version_vector)
                link.put(digest_key(self._swarm, self.core.agent_id), self._encode(digest))
            else:
                task = self._loop.create_task(self._fetch(link, action))
                self._fetches.add(task)
                task.add_done_callback(self._fetches.discard)
        self._arm(self.core.get_timer())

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
            self._take_landmark(received)
        self.core.fetch_finished(fetch.peer, fetch.origin, self._now())
        self._kick()
