"""The anti-entropy core: which (origin, seq) landmarks are held, what to publish, digest and fetch.

Pure (aioquic-style): no sockets, no clock, no global RNG. Inputs are method calls that take `now`;
outputs are `Publish` / `SendDigest` / `Fetch` events drained with `next_action()`, and `get_timer()`
says when `handle_timer(now)` wants to run. Payloads are opaque bytes: the core never decodes them.
Digests are scheduled by Trickle; gaps are fetched as ranges from ONE peer known to hold them. An
origin's puts reach a peer in order, so a seq missing below one held was lost and is fetched at once,
while seqs past the last one held are left to the origin's stream until it falls silent: on 50 drones
sharing two cores, fetching every gap a digest showed fetched 28,000 records, each also put.
"""
from __future__ import annotations

import bisect
import math
import random
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass, field

from drone_agent.gossip.actions import Action, Fetch, Publish, SendDigest
from drone_agent.gossip.ranges import is_valid_seq, to_ranges, valid_ranges
from drone_agent.gossip.trickle import TrickleParams, TrickleTimer
from protocol.keys import MAX_SEQ, is_valid_id


@dataclass(frozen=True, slots=True)
class GossipConfig:
    """Timing and the bounds that keep a hostile peer from making us do unbounded work."""

    trickle: TrickleParams = field(default_factory=TrickleParams)
    fetch_timeout: float = 3.0
    # A peer lacking only what we got in the last fresh_s seconds is no news: the put is on its way.
    # Likewise what an origin published past the last seq we hold of it, while its puts keep coming.
    fresh_s: float = 4.0
    max_fetch_items: int = 256
    max_sync_items: int = 256
    max_sync_ranges: int = 64  # per query, asked or served (protocol's MAX_SYNC_RANGES)
    max_digest_origins: int = 4096
    # While puts flow (one came in the last fresh_s), a lost one shows as a hole in its origin's stream
    # and digests are little use: with more live peers than this, Imin then stretches by peers /
    # peers_per_imin, so an agent hears about this many digests per Imin in a swarm of any size (50
    # flying drones each heard six a second and spent a fifth of their loop on them). Once puts stop,
    # digests are what finds a lost tail: Imin is back to its own, and the interval with it.
    peers_per_imin: int = 4

    def __post_init__(self) -> None:
        if self.fetch_timeout <= 0:
            raise ValueError(f"fetch_timeout must be > 0, got {self.fetch_timeout}")
        if self.fresh_s < 0:
            raise ValueError(f"fresh_s must be >= 0, got {self.fresh_s}")
        for name in ("max_fetch_items", "max_sync_items", "max_sync_ranges", "max_digest_origins", "peers_per_imin"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True, slots=True)
class _PendingFetch:
    """One fetch in flight for an origin: whom we asked, for which seqs, until when we wait."""

    peer: str
    seqs: frozenset[int]
    deadline: float


class GossipCore:
    """Anti-entropy state of one agent over a grow-only set of (origin, seq) -> payload."""

    def __init__(
        self, agent_id: str, rng: random.Random, now: float, config: GossipConfig | None = None
    ) -> None:
        if not is_valid_id(agent_id):
            raise ValueError(f"invalid agent id {agent_id!r}: expected 1..32 characters of [a-z0-9_-]")
        self.agent_id = agent_id
        self.config = config or GossipConfig()
        self.counters: Counter[str] = Counter()
        self._rng = rng
        self._held: dict[str, dict[int, bytes]] = {}
        self._contiguous: dict[str, int] = {}
        self._highest: dict[str, int] = {}  # per origin, the highest seq held
        self._streamed: dict[str, float] = {}  # per origin, when its stream last brought us a record
        self._last_put = -math.inf  # when any origin's stream last did
        self._stretched = False  # whether Trickle's Imin is stretched now (see GossipConfig.peers_per_imin)
        self._stream_checks: dict[str, float] = {}  # per origin, when to look again at a tail left to it
        self._advertised: dict[str, dict[str, int]] = {}
        self._offered: dict[str, int] = {}  # per origin, the highest seq any peer ever advertised
        self._up: set[str] = set()
        self._pending: dict[str, _PendingFetch] = {}
        self._avoid: dict[str, str] = {}
        self._holdoff: dict[str, float] = {}
        self._actions: deque[Action] = deque()
        self._trickle = TrickleTimer(self.config.trickle, rng, now)
        # Per origin whose contiguous top moved lately: (the top before, when that run of moves began).
        self._fresh: dict[str, tuple[int, float]] = {}

    # --- what we hold -------------------------------------------------------------------------

    def version_vector(self) -> dict[str, int]:
        """Highest seq per origin such that every seq from 0 up to it is held."""
        return {origin: seq for origin, seq in self._contiguous.items() if seq >= 0}

    def holds(self, origin: str, seq: int) -> bool:
        return seq in self._held.get(origin, {})

    def held_keys(self) -> frozenset[tuple[str, int]]:
        """Every (origin, seq) held: two agents agree when these sets are equal."""
        return frozenset((o, s) for o, seqs in self._held.items() for s in seqs)

    @property
    def peers(self) -> frozenset[str]:
        """Peers currently known to be up (liveliness, or a digest heard from them)."""
        return frozenset(self._up)

    @property
    def fetches_in_flight(self) -> int:
        """Fetches asked and not yet answered, failed or timed out."""
        return len(self._pending)

    def payload(self, origin: str, seq: int) -> bytes | None:
        return self._held.get(origin, {}).get(seq)

    def restore(self, origin: str, seq: int, payload: bytes) -> bool:
        """Load a landmark from local state at start-up (nothing is published); True if new."""
        self._check_local(origin, seq, payload)
        return self._store(origin, seq, payload)

    def add_local(self, seq: int, payload: bytes, now: float) -> None:
        """Our own new landmark (already committed to state): hold it and publish it."""
        self._check_local(self.agent_id, seq, payload)
        if self.holds(self.agent_id, seq):
            raise ValueError(f"own seq {seq} is already held: seqs are never reused")
        self._store_fresh(self.agent_id, seq, payload, now)
        self._actions.append(Publish(self.agent_id, seq, payload))
        self.counters["out.publish"] += 1
        self.counters["out.publish_bytes"] += len(payload)

    @staticmethod
    def _check_local(origin: str, seq: int, payload: bytes) -> None:
        if not is_valid_id(origin):
            raise ValueError(f"bad origin id {origin!r}")
        if not is_valid_seq(seq):
            raise ValueError(f"seq must be an int in 0..{MAX_SEQ}, got {seq!r}")
        if not isinstance(payload, bytes):
            raise TypeError(f"payload must be bytes, got {type(payload).__name__}")

    def _store(self, origin: str, seq: int, payload: bytes) -> bool:
        seqs = self._held.setdefault(origin, {})
        if seq in seqs:
            if seqs[seq] != payload:
                self.counters["reject.conflicting_payload"] += 1
            return False
        seqs[seq] = payload
        self._highest[origin] = max(self._highest.get(origin, -1), seq)
        top = self._contiguous.get(origin, -1)
        while top + 1 in seqs:
            top += 1
        self._contiguous[origin] = top
        return True

    # --- inputs from peers --------------------------------------------------------------------

    def receive_landmark(self, origin: str, seq: int, payload: bytes, now: float, *, fetched: bool = False) -> bool:
        """A landmark from a put, or a fetch reply when `fetched`; True when new (the caller stores it)."""
        if not (is_valid_id(origin) and is_valid_seq(seq) and isinstance(payload, bytes)):
            self.counters["reject.bad_landmark"] += 1
            return False
        if not fetched:
            self._streamed[origin] = self._last_put = now
        if not self._store_fresh(origin, seq, payload, now):
            self.counters["in.duplicate"] += 1
            self.counters["in.duplicate_bytes"] += len(payload)
            return False
        self.counters["in.landmark"] += 1
        self.counters["in.landmark_bytes"] += len(payload)
        self._origin_holds(origin, seq)
        pending = self._pending.get(origin)
        if pending is not None and all(self.holds(origin, s) for s in pending.seqs):
            del self._pending[origin]
        self._plan_fetch(origin, now)
        return True

    def receive_digest(self, peer: str, version_vector: Mapping[str, int], now: float) -> None:
        """A peer's version vector: feeds Trickle and starts fetches for what it holds and we lack."""
        vv = self._valid_vector(peer, version_vector)
        if vv is None:
            self.counters["reject.bad_digest"] += 1
            return
        self.counters["in.digest"] += 1
        self._up.add(peer)
        self._stretch_digests(now)
        known = self._advertised.setdefault(peer, {})
        for origin, seq in vv.items():
            if known.get(origin, -1) >= seq:
                continue  # this peer told us as much before: nothing below would change
            known[origin] = seq
            self._origin_holds(origin, seq)  # also notes the offer
        ours = self.version_vector()
        if vv == ours:
            self._trickle.hear_consistent()
            return
        self.counters["in.digest_inconsistent"] += 1
        if any(vv.get(origin, -1) < self._settled_top(origin, seq, now) for origin, seq in ours.items()):
            # The peer lacks something we have held for a while: speed our digests up so it hears of it.
            self._trickle.hear_inconsistent(now)
        elif not any(vv.get(origin, -1) < seq for origin, seq in ours.items()):
            # The peer holds all we hold and more: we pull, and our digest would tell no one anything.
            self._trickle.hear_consistent()
        # Else it lacks only what is still on its way to it. Counting that as news reset fifty
        # flying agents' digests to Imin all flight long: each heard a dozen a second.
        for origin, seq in sorted(vv.items()):
            if seq > self._contiguous.get(origin, -1):
                self._plan_fetch(origin, now)

    def _store_fresh(self, origin: str, seq: int, payload: bytes, now: float) -> bool:
        """`_store`, noting when the origin's contiguous top moves (restored records are not fresh)."""
        before = self._contiguous.get(origin, -1)
        stored = self._store(origin, seq, payload)
        if self._contiguous.get(origin, -1) != before:
            fresh = self._fresh.get(origin)
            if fresh is None or now - fresh[1] >= self.config.fresh_s:
                self._fresh[origin] = (before, now)
        return stored

    def _settled_top(self, origin: str, top: int, now: float) -> int:
        """Our contiguous top of `origin` (now `top`) without what came in the last fresh_s to 2 * fresh_s."""
        fresh = self._fresh.get(origin)
        return top if fresh is None or now - fresh[1] >= self.config.fresh_s else fresh[0]

    def _origin_holds(self, origin: str, seq: int) -> None:
        """An origin holds all its own seqs up to any one known to exist: an implicit advertisement."""
        if origin != self.agent_id:
            known = self._advertised.setdefault(origin, {})
            known[origin] = max(known.get(origin, -1), seq)
            self._offered[origin] = max(self._offered.get(origin, -1), seq)

    def _valid_vector(self, peer: object, vv: object) -> dict[str, int] | None:
        if not is_valid_id(peer) or peer == self.agent_id or not isinstance(vv, Mapping):
            return None
        if len(vv) > self.config.max_digest_origins:
            return None
        if not all(is_valid_id(o) and is_valid_seq(s) for o, s in vv.items()):
            return None
        return dict(vv)

    def serve_sync(self, origin: str, ranges: object) -> list[tuple[int, bytes]]:
        """Answer a peer's directed catch-up: the held (seq, payload) in `ranges`, capped in count."""
        checked = valid_ranges(ranges, self.config.max_sync_ranges)
        if checked is None or not is_valid_id(origin):
            self.counters["reject.bad_sync_query"] += 1
            return []
        seqs = self._held.get(origin, {})
        ordered = sorted(seqs)
        out: list[tuple[int, bytes]] = []
        for lo, hi in checked:
            for seq in ordered[bisect.bisect_left(ordered, lo) : bisect.bisect_right(ordered, hi)]:
                if len(out) == self.config.max_sync_items:
                    break
                out.append((seq, seqs[seq]))
        self.counters["sync.served"] += len(out)
        self.counters["sync.served_bytes"] += sum(len(p) for _, p in out)
        return out

    def fetch_finished(self, peer: str, origin: str, now: float) -> None:
        """The reply to a Fetch has ended (or failed): what it lacked is asked of another peer now."""
        pending = self._pending.get(origin)
        if pending is None or pending.peer != peer:
            return
        del self._pending[origin]
        if not all(self.holds(origin, s) for s in pending.seqs):
            self.counters["fetch.incomplete"] += 1
            self._avoid[origin] = peer
        self._plan_fetch(origin, now)

    # --- liveliness and time ------------------------------------------------------------------

    def peer_up(self, peer: str, now: float) -> None:
        """A peer's liveliness token appeared: a new neighbour, so digests speed up (Trickle reset)."""
        if not is_valid_id(peer) or peer == self.agent_id:
            return
        self._up.add(peer)
        self._stretch_digests(now)
        self._trickle.hear_inconsistent(now)

    def peer_down(self, peer: str, now: float) -> None:
        """A peer went away: forget what it advertised and move its fetches to someone else."""
        if not is_valid_id(peer):
            return
        self._up.discard(peer)
        self._advertised.pop(peer, None)
        for origin, pending in sorted(self._pending.items()):
            if pending.peer == peer:
                del self._pending[origin]
                self._plan_fetch(origin, now)

    def _stretch_digests(self, now: float) -> None:
        """Set Trickle's stretch for the next reset or doubling (see GossipConfig.peers_per_imin)."""
        stretched = now < self._last_put + self.config.fresh_s and len(self._up) > self.config.peers_per_imin
        self._trickle.stretch(len(self._up) / self.config.peers_per_imin if stretched else 1.0)
        if self._stretched and not stretched:
            self._trickle.hear_inconsistent(now)
        self._stretched = stretched

    def handle_timer(self, now: float) -> None:
        """Run whatever is due: a Trickle digest, fetch timeouts (retried at another peer), hold-offs."""
        self._stretch_digests(now)
        while self._trickle.get_timer() <= now:
            if self._trickle.handle_timer(now):
                self._actions.append(SendDigest(self.version_vector()))
                self.counters["out.digest"] += 1
        for origin, pending in sorted(self._pending.items()):
            if pending.deadline <= now:
                del self._pending[origin]
                self.counters["fetch.timeout"] += 1
                self._avoid[origin] = pending.peer
                self._plan_fetch(origin, now)
        for waits in (self._holdoff, self._stream_checks):
            for origin, when in sorted(waits.items()):
                if when <= now:
                    del waits[origin]
                    self._plan_fetch(origin, now)

    def get_timer(self) -> float | None:
        """The earliest instant `handle_timer` has work (Trickle always runs, so never None today)."""
        deadlines = [p.deadline for p in self._pending.values()]
        puts_stop = [self._last_put + self.config.fresh_s] if self._stretched else []
        return min([self._trickle.get_timer(), *deadlines, *self._holdoff.values(), *self._stream_checks.values(),
                    *puts_stop])

    def next_action(self) -> Action | None:
        """The next event to send, oldest first; None when drained."""
        return self._actions.popleft() if self._actions else None

    # --- fetch planning -----------------------------------------------------------------------

    def _plan_fetch(self, origin: str, now: float) -> None:
        """Ask ONE live peer that advertised them for the seqs of `origin` we lack (one fetch at a time)."""
        if origin in self._pending or self._holdoff.get(origin, now) > now:
            return
        if self._offered.get(origin, -1) <= self._contiguous.get(origin, -1):
            return  # nobody ever offered more than we hold: the common case of a fresh put, O(1)
        offers = {
            peer: vv[origin]
            for peer, vv in self._advertised.items()
            if peer in self._up and origin in vv
        }
        target = min(max(offers.values(), default=-1), self._fetchable_top(origin, now))
        missing = self._missing(origin, target)
        if not missing:
            return
        candidates = sorted(p for p, top in offers.items() if top >= missing[0])
        avoided = self._avoid.pop(origin, None)
        if avoided in candidates:
            if len(candidates) == 1:
                # Only the peer that just failed us has them: ask it again, but not before a timeout.
                self._holdoff[origin] = now + self.config.fetch_timeout
                return
            candidates.remove(avoided)
        peer = self._rng.choice(candidates)
        ranges = to_ranges(s for s in missing if s <= offers[peer])[: self.config.max_sync_ranges]
        wanted = [s for s in missing if any(lo <= s <= hi for lo, hi in ranges)]
        self._pending[origin] = _PendingFetch(peer, frozenset(wanted), now + self.config.fetch_timeout)
        self._actions.append(Fetch(peer, origin, ranges))
        self.counters["out.fetch"] += 1
        self.counters["out.fetch_seqs"] += len(wanted)

    def _fetchable_top(self, origin: str, now: float) -> int:
        """The highest seq of `origin` to fetch now: the last one held while its stream brought a record
        in the last fresh_s (the rest is on its way; looked at again when that runs out), else any."""
        silent_from = self._streamed.setdefault(origin, now) + self.config.fresh_s  # first heard of: on its way
        if now >= silent_from:
            return MAX_SEQ
        self._stream_checks[origin] = silent_from
        return self._highest.get(origin, -1)

    def _missing(self, origin: str, target: int) -> list[int]:
        """Up to max_fetch_items seqs in (contiguous, target] not held, in order (bounded work)."""
        held = self._held.get(origin, {})
        out: list[int] = []
        seq = self._contiguous.get(origin, -1) + 1
        while seq <= target and len(out) < self.config.max_fetch_items:
            if seq not in held:
                out.append(seq)
            seq += 1
        return out

