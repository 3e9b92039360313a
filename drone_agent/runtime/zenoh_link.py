"""The Zenoh adapter: owns one session and turns it into calls on the loop thread, bytes counted per kind.

Thin on purpose (the gossip logic is the pure core's): it declares the subscribers for peers'
landmarks (alone or in batches, each record handed over as if it came alone) and digests, the
liveliness token and subscriber, and the queryables the agent serves; it puts, and gets with
callbacks: a get holds no thread while it waits (queries that held the loop's worker threads kept
50 agents' state commits and catch-ups waiting for one another), and replies still reach this
process's own queryables. Zenoh callbacks only append to a bounded inbox (queries ahead of samples)
and wake the loop once per batch. Payloads stay opaque bytes: an injected `decode(key, payload)`
judges them, and what it rejects is counted per reason and per peer and logged at most once per
peer per minute, never raised.
"""
from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

import zenoh

from protocol.batch import decode_batch
from protocol.errors import ProtocolError
from protocol.keys import (
    KeyKind,
    ParsedKey,
    agent_key,
    alive_key,
    check_id,
    kind_wildcard,
    origin_wildcard,
    parse_key,
    sync_key,
)
from protocol.models import Traffic

LOG = logging.getLogger(__name__)
UNKNOWN_PEER = "?"
MAX_TRACKED_PEERS = 1024  # forged ids must not grow the per-peer tables without bound
DRAIN_CHUNK = 16  # messages handled per turn of the loop: a catch-up burst never holds a frame back
Decoder = Callable[[ParsedKey, bytes], object]  # (the key the payload came on, parsed; the payload)
QUERY_END_MARGIN_S = 5.0


def _resolve(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)


@dataclass(frozen=True, slots=True)
class Received:
    """A payload that parsed and decoded: its key, the bytes as they came, and the decoded message."""

    key: ParsedKey
    payload: bytes
    message: object


@dataclass(frozen=True, slots=True)
class IncomingQuery:
    """A query to one of our queryables: the concrete key asked, its parameters, its decoded payload."""

    key: str
    parameters: str
    message: object | None


QueryHandler = Callable[[IncomingQuery], Iterable[tuple[str, bytes]]]


class LinkListener(Protocol):
    """What the agent implements to hear from the link; called on the loop thread only."""

    def landmark_received(self, received: Received) -> None: ...

    def digest_received(self, received: Received) -> None: ...

    def peer_changed(self, peer: str, alive: bool) -> None: ...


@dataclass(slots=True)
class _KindTraffic:
    msgs_in: int = 0
    bytes_in: int = 0
    msgs_out: int = 0
    bytes_out: int = 0


class ZenohLink:
    """One Zenoh session for one agent; use as a context manager from inside the running loop."""

    def __init__(
        self,
        config: zenoh.Config,
        swarm: str,
        agent: str,
        decode: Decoder,
        listener: LinkListener,
        *,
        clock: Callable[[], float] = time.monotonic,
        inbox_limit: int = 65536,
        max_replies: int = 4096,
        log_every: float = 60.0,
    ) -> None:
        self.swarm = check_id(swarm, "swarm id")
        self.agent = check_id(agent, "agent id")
        self.rejected: Counter[str] = Counter()
        self.rejected_by_peer: Counter[tuple[str, str]] = Counter()
        self.wakeups = 0
        self.handler_errors = 0
        self._config = config
        self._decode = decode
        self._listener = listener
        self._clock = clock
        self._inbox_limit = inbox_limit
        self._max_replies = max_replies
        self._log_every = log_every
        self._last_logged: dict[str, float] = {}
        self._traffic: dict[KeyKind, _KindTraffic] = {kind: _KindTraffic() for kind in KeyKind}
        self._handlers: dict[KeyKind, QueryHandler] = {}
        self._lock = threading.Lock()
        self._inbox: deque[tuple[str, object]] = deque()
        # Queries are someone waiting (a peer's catch-up, an operator's status): they go before the
        # samples queued ahead of them. Behind thousands of samples on 50 crowded drones, status
        # replies took 5 s (median; up to 21 s); queries first, 1 s (up to 4).
        self._queries: deque[tuple[str, object]] = deque()
        self._inbox_dropped = 0
        self._wake_pending = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._session: zenoh.Session | None = None
        self._declared: list[object] = []

    # --- lifecycle ----------------------------------------------------------------------------

    def __enter__(self) -> ZenohLink:
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def open(self) -> None:
        """Open the session and declare subscribers and the liveliness token (needs a running loop)."""
        if self._session is not None:
            raise RuntimeError("the Zenoh link is already open")
        self._loop = asyncio.get_running_loop()
        session = zenoh.open(self._config)
        self._session = session
        try:
            remote = zenoh.Locality.REMOTE
            for kind in (KeyKind.LANDMARK, KeyKind.BATCH, KeyKind.DIGEST):
                self._declared.append(
                    session.declare_subscriber(
                        kind_wildcard(self.swarm, kind), self._on_sample, allowed_origin=remote
                    )
                )
            self._declared.append(session.liveliness().declare_token(alive_key(self.swarm, self.agent)))
            self._declared.append(
                session.liveliness().declare_subscriber(
                    kind_wildcard(self.swarm, KeyKind.ALIVE), self._on_alive, history=True
                )
            )
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close the session (idempotent); later Zenoh callbacks are dropped."""
        with self._lock:
            session, self._session = self._session, None
            pending = list(self._queries) + list(self._inbox)
            self._inbox.clear()
            self._queries.clear()
        for tag, item in pending:
            if tag == "query":
                item[1].drop()  # type: ignore[index]
        self._declared.clear()
        if session is not None:
            session.close()  # type: ignore[no-untyped-call]

    def _require_session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("the Zenoh link is not open")
        return self._session

    # --- what the agent calls -----------------------------------------------------------------

    def serve(self, kind: KeyKind, handler: QueryHandler) -> str:
        """Declare our queryable for `kind` (sync, status, map, or img of our own landmarks); its key."""
        if kind is KeyKind.IMAGE:
            key = origin_wildcard(self.swarm, kind, self.agent)
        elif kind in (KeyKind.SYNC, KeyKind.STATUS, KeyKind.MAP):
            key = agent_key(self.swarm, kind, self.agent)
        else:
            raise ValueError(f"{kind.value} is not something an agent serves")
        if kind in self._handlers:
            raise ValueError(f"a {kind.value} queryable is already declared")
        self._handlers[kind] = handler
        session = self._require_session()
        self._declared.append(
            session.declare_queryable(key, lambda query: self._push("query", (kind, query)))
        )
        return key

    def put(self, key: str, payload: bytes) -> None:
        """Put `payload` on `key` (one of ours, built with protocol/keys.py) and count it."""
        kind = parse_key(key).kind
        self._require_session().put(key, payload)
        self._count_out(kind, len(payload))

    async def get(self, selector: str, payload: bytes | None = None, timeout: float = 2.0) -> list[Received]:
        """Query `selector`; once it ends (or `timeout` passes), the replies that decode, counted under its kind."""
        kind = parse_key(selector).kind
        self._count_out(kind, len(payload or b""))
        raw = await self._replies(selector, payload, timeout)
        out: list[Received] = []
        for key, body in raw:
            self._count_in(kind, len(body))
            received = self._accept(key, body)
            if received is not None:
                out.append(received)
        return out

    async def fetch(self, peer: str, request: bytes, timeout: float = 2.0) -> list[Received]:
        """A directed catch-up: ask only `peer`'s sync queryable; keep the landmark replies."""
        replies = await self.get(sync_key(self.swarm, peer), request, timeout)
        landmarks = [r for r in replies if r.key.kind is KeyKind.LANDMARK]
        for _ in range(len(replies) - len(landmarks)):
            self._reject("unexpected_reply", peer, "a sync reply that is not a landmark")
        return landmarks

    def traffic(self) -> dict[KeyKind, Traffic]:
        """Messages and bytes in and out per key kind, as the Status message carries them."""
        return {
            kind: Traffic(msgs_in=t.msgs_in, bytes_in=t.bytes_in, msgs_out=t.msgs_out, bytes_out=t.bytes_out)
            for kind, t in self._traffic.items()
        }

    def rejections(self) -> Counter[str]:
        """Rejected inputs per reason, including samples dropped because the inbox was full."""
        with self._lock:
            dropped = self._inbox_dropped
        total = Counter(self.rejected)
        if dropped:
            total["inbox_full"] += dropped
        return total

    # --- Zenoh threads: hand over and wake the loop once per batch ----------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._push("sample", sample)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self._push("alive", sample)

    def _push(self, tag: str, item: object) -> None:
        with self._lock:
            if self._session is None or self._loop is None:
                return
            if len(self._inbox) + len(self._queries) >= self._inbox_limit:
                self._inbox_dropped += 1
                if isinstance(item, tuple) and isinstance(item[1], zenoh.Query):
                    item[1].drop()  # type: ignore[no-untyped-call]
                return
            (self._queries if tag == "query" else self._inbox).append((tag, item))
            if self._wake_pending:
                return
            self._wake_pending = True
            loop = self._loop
        try:
            loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # the loop has closed: nobody is left to hear it
            with self._lock:
                self._wake_pending = False

    async def _replies(self, selector: str, payload: bytes | None, timeout: float) -> list[tuple[str, bytes]]:
        """(key, payload) of a query's first max_replies good replies, collected on Zenoh's threads."""
        loop = asyncio.get_running_loop()
        ended: asyncio.Future[None] = loop.create_future()
        out: list[tuple[str, bytes]] = []

        def on_reply(reply: zenoh.Reply) -> None:
            sample = reply.ok
            if sample is not None and len(out) < self._max_replies:
                out.append((str(sample.key_expr), sample.payload.to_bytes()))

        def on_end() -> None:  # Zenoh drops the callback once the query is over
            try:
                loop.call_soon_threadsafe(_resolve, ended)
            except RuntimeError:  # the loop has closed: nobody is waiting any more
                pass

        try:
            self._require_session().get(
                selector,
                zenoh.handlers.Callback(on_reply, on_end),
                payload=payload,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                accept_replies=zenoh.ReplyKeyExpr.ANY,
                timeout=timeout,
            )
            # Zenoh ends every query by its timeout; the margin only bounds a wait it would never end.
            await asyncio.wait_for(asyncio.shield(ended), timeout + QUERY_END_MARGIN_S)
        except zenoh.ZError as error:  # e.g. the session closed mid-query: what came is kept
            LOG.info("get %s ended early: %s", selector, error)
        except TimeoutError:
            LOG.warning("get %s did not end within %.1f s of its timeout", selector, QUERY_END_MARGIN_S)
        return list(out)

    # --- the loop thread ----------------------------------------------------------------------

    def _drain(self) -> None:
        """Handle up to DRAIN_CHUNK messages, then let the loop's other work (a camera frame) run first."""
        with self._lock:
            queries = [self._queries.popleft() for _ in range(min(len(self._queries), DRAIN_CHUNK))]
            batch = queries + [self._inbox.popleft() for _ in range(min(len(self._inbox), DRAIN_CHUNK - len(queries)))]
            more = bool(self._inbox) or bool(self._queries)
            self._wake_pending = more
        self.wakeups += 1
        if more and self._loop is not None:
            self._loop.call_soon(self._drain)
        for tag, item in batch:
            try:
                if tag == "sample":
                    self._handle_sample(item)  # type: ignore[arg-type]
                elif tag == "alive":
                    self._handle_alive(item)  # type: ignore[arg-type]
                else:
                    self._handle_query(*item)  # type: ignore[misc]
            except Exception:  # a bug on our side must cost one message, not the rest of the batch
                self.handler_errors += 1
                LOG.exception("handling a %s from the Zenoh link failed", tag)

    def _handle_sample(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        parsed = self._parsed(key)
        if parsed is None:
            return
        self._count_in(parsed.kind, len(payload))
        if parsed.kind is KeyKind.BATCH:
            self._handle_batch(parsed, payload)
            return
        received = self._decoded(parsed, payload)
        if received is None:
            return
        if parsed.kind is KeyKind.LANDMARK:
            self._listener.landmark_received(received)
        elif parsed.kind is KeyKind.DIGEST:
            self._listener.digest_received(received)

    def _handle_batch(self, parsed: ParsedKey, payload: bytes) -> None:
        """Each record of a batch, decoded and heard as if it had arrived alone on its lm key."""
        assert parsed.seq is not None  # parse_key gives every per-landmark kind a seq
        try:
            records = decode_batch(payload, parsed.seq)
        except ProtocolError as error:
            self._reject(error.reason.value, parsed.agent, error.detail)
            return
        for seq, body in records:
            record_key = ParsedKey(parsed.swarm, KeyKind.LANDMARK, parsed.agent, seq)
            received = self._decoded(record_key, body)
            if received is not None:
                self._listener.landmark_received(received)

    def _handle_alive(self, sample: zenoh.Sample) -> None:
        try:
            parsed = parse_key(str(sample.key_expr))
        except ProtocolError as error:
            self._reject(error.reason.value, UNKNOWN_PEER, error.detail)
            return
        if parsed.kind is KeyKind.ALIVE and parsed.agent != self.agent:
            self._listener.peer_changed(parsed.agent, sample.kind == zenoh.SampleKind.PUT)

    def _handle_query(self, kind: KeyKind, query: zenoh.Query) -> None:
        """Decode, ask the agent's handler, reply from the loop thread, and always drop the query."""
        try:
            key = str(query.key_expr)
            body = query.payload.to_bytes() if query.payload is not None else b""
            self._count_in(kind, len(body))
            message: object | None = None
            if body:
                received = self._accept(key, body)
                if received is None:
                    return
                message = received.message
            try:
                replies = list(self._handlers[kind](IncomingQuery(key, str(query.parameters), message)))
            except Exception:  # our handler's bug: log it, answer nothing, keep the batch going
                self.handler_errors += 1
                LOG.exception("the %s queryable handler failed", kind.value)
                return
            for reply_key, reply_payload in replies:
                try:
                    query.reply(reply_key, reply_payload)
                except zenoh.ZError as error:  # e.g. sync replies on lm/ keys to a querier that did not
                    # accept replies on other keys: that querier's choice, never a reason to stop the batch
                    self._reject("reply_refused", UNKNOWN_PEER, str(error))
                    return
                self._count_out(kind, len(reply_payload))
        finally:
            query.drop()  # type: ignore[no-untyped-call]

    def _accept(self, key: str, payload: bytes) -> Received | None:
        """Parse the key and decode the payload; a rejection is counted and logged, never raised."""
        parsed = self._parsed(key)
        return None if parsed is None else self._decoded(parsed, payload)

    def _parsed(self, key: str) -> ParsedKey | None:
        try:
            return parse_key(key)
        except ProtocolError as error:
            self._reject(error.reason.value, UNKNOWN_PEER, error.detail)
            return None

    def _decoded(self, parsed: ParsedKey, payload: bytes) -> Received | None:
        try:
            message = self._decode(parsed, payload)
        except ProtocolError as error:
            self._reject(error.reason.value, parsed.agent, error.detail)
            return None
        except Exception as error:  # a decoder bug must not let a peer's bytes stop the agent
            self._reject("decoder_error", parsed.agent, repr(error))
            return None
        return Received(parsed, payload, message)

    def _reject(self, reason: str, peer: str, detail: str) -> None:
        if peer not in self._last_logged and len(self._last_logged) >= MAX_TRACKED_PEERS:
            peer = UNKNOWN_PEER
        self.rejected[reason] += 1
        self.rejected_by_peer[(peer, reason)] += 1
        now = self._clock()
        last = self._last_logged.get(peer)
        if last is None or now - last >= self._log_every:
            self._last_logged[peer] = now
            LOG.warning("dropped input from peer=%s reason=%s detail=%s", peer, reason, detail[:200])

    def _count_in(self, kind: KeyKind, size: int) -> None:
        traffic = self._traffic[kind]
        traffic.msgs_in += 1
        traffic.bytes_in += size

    def _count_out(self, kind: KeyKind, size: int) -> None:
        traffic = self._traffic[kind]
        traffic.msgs_out += 1
        traffic.bytes_out += size
