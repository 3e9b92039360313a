"""The deterministic global map: a pure function of the landmarks (and pair hints) held, with a short hash.

`GlobalMapBuilder.add()` takes landmarks in any order; `build()` recomputes only the origin pairs whose
sides changed (cached by a fingerprint of both sides), places origins along the strongest chains and
fuses landmarks. Same set => same map => same `digest`, byte for byte. With top_k=1 (the agent's
setting) a pair's candidates come from a CandidateCache, which correlates only the landmarks that are
new, so a rebuild costs what arrived, not what is held; other settings correlate whole blocks.

Two ways to find a pair's alignment. With no `searcher`, the builder searches every pair itself. With
`searcher` set (an agent's own id), it searches only the pairs its own origin is in and reports what
it found (`findings(limit)`, to publish as hints); every edge of the map, its own included, then comes
from verified hints (`add_hints()`), so every agent holding the same landmarks and hints builds the
same map while each searches N - 1 pairs instead of N(N - 1)/2. It then also correlates only what it
needs: its own pairs (a CandidateCache focused on it) and the pairs that have hints (whole blocks);
landmarks fuse across hinted pairs only, the pairs every agent holding the hints examines alike.
"""
from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np

from drone_agent.mapping.candidate_cache import CandidateCache
from drone_agent.mapping.correlation import HistogramRows, correlations
from drone_agent.mapping.frame_graph import Edge, OriginFrame
from drone_agent.mapping.fusion import (
    FusedLandmark,
    MatchedPair,
    PlacedOrigin,
    fuse_landmarks,
)
from drone_agent.mapping.hints import NO_HINT, PairHint, hint_matches, verify_hint
from drone_agent.mapping.landmark import HISTOGRAM_BINS, MapLandmark, checked_columns
from drone_agent.mapping.matching import Candidates, candidates_from_scores
from drone_agent.mapping.params import MappingParams
from drone_agent.mapping.ransac import WEAK, AlignmentResult, robust_align
from drone_agent.mapping.refine import Dropped, EdgeMatches, place_and_refine
from drone_agent.mapping.transform import RigidTransform

ENCODING_VERSION = 2  # 2: landmarks as int64 columns after the JSON header
MM = 1000.0
MICRO = 1_000_000.0


@dataclass(frozen=True)
class OriginSet:
    """One origin's landmarks sorted by seq, as arrays, with a fingerprint of exactly this content."""

    origin: str
    seqs: np.ndarray
    positions: np.ndarray
    rows: HistogramRows
    fingerprint: bytes

    @classmethod
    def of(cls, origin: str, landmarks: Iterable[MapLandmark], limit: int | None = None) -> OriginSet:
        """The origin's landmarks by seq; only the `limit` lowest seqs when given."""
        ordered = sorted(landmarks, key=lambda lm: lm.seq)[:limit]
        return cls.of_columns(origin, *_columns([lm.seq for lm in ordered],
                                                [(lm.position, lm.histogram) for lm in ordered]))

    @classmethod
    def of_columns(cls, origin: str, seqs: np.ndarray, positions: np.ndarray, histograms: np.ndarray) -> OriginSet:
        """The origin's landmarks from columns already sorted by seq (kept as given: views stay views)."""
        digest = hashlib.blake2b(origin.encode(), digest_size=16)
        for part in (seqs, positions, histograms):
            digest.update(part.tobytes())
        return cls(origin, seqs, positions, HistogramRows.of(histograms), digest.digest())


Row = tuple[np.ndarray, np.ndarray]  # a landmark's position and histogram


@dataclass(frozen=True)
class HeldOrigin:
    """Every landmark held of one origin, sorted by seq, as read-only columns: what the builder keeps
    instead of an object per landmark (12,767 landmarks of a 50-drone run: 10.6 MiB as objects, 6.7 MiB
    as columns), and what its OriginSet views without a copy."""

    seqs: np.ndarray
    positions: np.ndarray
    histograms: np.ndarray

    @classmethod
    def empty(cls) -> HeldOrigin:
        return cls(*_columns([], []))

    def __len__(self) -> int:
        return int(self.seqs.size)

    def where(self, seqs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each of `seqs`: its row here, and whether it is held (the row means nothing where not)."""
        at = np.searchsorted(self.seqs, seqs)
        if not len(self):
            return at, np.zeros(seqs.size, dtype=bool)
        return at, self.seqs[np.minimum(at, len(self) - 1)] == seqs

    def row(self, index: int) -> Row:
        return self.positions[index], self.histograms[index]

    def merged(self, seqs: np.ndarray, positions: np.ndarray, histograms: np.ndarray) -> HeldOrigin:
        """These columns with the rows given put in (distinct seqs): a held seq's row replaced, a new one inserted."""
        kept = ~np.isin(self.seqs, seqs)
        every = np.concatenate([self.seqs[kept], seqs])
        order = np.argsort(every, kind="stable")
        columns = (every[order], np.concatenate([self.positions[kept], positions])[order],
                   np.concatenate([self.histograms[kept], histograms])[order])
        for column in columns:
            column.setflags(write=False)
        return HeldOrigin(*columns)


def _columns(seqs: Iterable[int], rows: Iterable[Row]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows as (seqs, positions, histograms) columns, in the order given."""
    listed = list(rows)
    return (np.fromiter(seqs, dtype=np.int64, count=len(listed)),
            np.array([p for p, _ in listed], dtype=np.float64).reshape(-1, 3),
            np.array([h for _, h in listed], dtype=np.uint8).reshape(-1, HISTOGRAM_BINS))


@dataclass(frozen=True)
class PairStats:
    """Accepted or rejected alignment of origins a < b (transform maps a's frame into b's)."""

    a: str
    b: str
    accepted: bool
    reason: str
    candidates: int
    inliers: int
    rms_m: float
    b_from_a: RigidTransform | None
    false_alarms: float


@dataclass(frozen=True)
class PairOutcome:
    """What the cache keeps per pair: the statistics, the candidates, and what they were computed from."""

    stats: PairStats
    match: MatchedPair
    fingerprints: tuple[bytes, bytes]
    candidate_key: bytes
    inlier_mask: np.ndarray  # over the candidates, in order (their indices shift when seqs are inserted)

    @property
    def inliers(self) -> MatchedPair:
        """The accepted transform's inlier matches (none when rejected)."""
        return MatchedPair(self.match.a, self.match.b, self.match.index_a[self.inlier_mask],
                           self.match.index_b[self.inlier_mask])


@dataclass(frozen=True)
class GlobalMap:
    """Every origin's frame, the fused landmarks, per-pair statistics and the map's short hash."""

    frames: dict[str, OriginFrame]
    landmarks: list[FusedLandmark]
    pairs: dict[tuple[str, str], PairStats]
    digest: str
    canonical: bytes = field(repr=False)

    def to_frame(self, origin: str, points: np.ndarray) -> np.ndarray:
        """Points from `origin`'s local frame into its component's reference frame."""
        return self.frames[origin].root_from_origin.apply(points)


def pair_seed(a: str, b: str) -> int:
    """RANSAC seed from the pair's ids (blake2b, not Python's salted hash): same on every drone."""
    return int.from_bytes(hashlib.blake2b(f"{a}\x00{b}".encode(), digest_size=8).digest(), "big")


def align_pair(first: OriginSet, second: OriginSet, params: MappingParams) -> PairOutcome:
    """Candidates by correlation, then the robust estimate of second_from_first (first.origin < second)."""
    candidates, key = scored_candidates(first, second, correlations(first.rows, second.rows), params)
    return align_candidates(first, second, candidates, key, params)


def _candidate_key(first: OriginSet, second: OriginSet, index_a: np.ndarray, index_b: np.ndarray) -> bytes:
    """Fingerprint of exactly what RANSAC sees for a pair: the matched positions, in order."""
    digest = hashlib.blake2b(f"{first.origin}\x00{second.origin}".encode(), digest_size=16)
    digest.update(first.positions[index_a])  # fancy indexing gives a C-contiguous copy: hashed as its bytes
    digest.update(second.positions[index_b])
    return digest.digest()


def scored_candidates(first: OriginSet, second: OriginSet, scores: np.ndarray,
                      params: MappingParams) -> tuple[Candidates, bytes]:
    """The pair's candidates from its correlation block (first x second), and their fingerprint."""
    candidates = candidates_from_scores(scores, params.min_correlation, params.top_k, params.mutual)
    return candidates, _candidate_key(first, second, candidates.index_a, candidates.index_b)


def align_candidates(first: OriginSet, second: OriginSet, candidates: Candidates, key: bytes,
                     params: MappingParams, cached: PairOutcome | None = None) -> PairOutcome:
    """The pair's outcome from its candidates (fingerprinted by `key`); RANSAC only if `cached` saw others."""
    match = MatchedPair(first.origin, second.origin, candidates.index_a, candidates.index_b)
    if cached is not None and cached.candidate_key == key:
        return _outcome(first, second, match, key, cached.stats, cached.inlier_mask)
    rng = np.random.default_rng(pair_seed(first.origin, second.origin))
    result: AlignmentResult = robust_align(first.positions[candidates.index_a],
                                           second.positions[candidates.index_b], params, rng)
    return _outcome_of(first, second, match, key, result)


def distinct_claims(hints: Iterable[PairHint]) -> list[PairHint]:
    """A pair's hints in publisher order, each claim once: the first publisher of the same matches stands for
    the rest. Verifying a claim reads only its matches, so a repeat would end the same and win no tie.

    Once the flights end, the two drones of a pair hold the same landmarks and search them with the same
    seed: a 50-drone run's peers published 104 of their 258 hints with the claim of an earlier one."""
    seen: set[tuple[tuple[int, int], ...]] = set()
    distinct = []
    for hint in sorted(hints, key=lambda h: h.publisher):
        if hint.matches not in seen:
            seen.add(hint.matches)
            distinct.append(hint)
    return distinct


def verify_hints(first: OriginSet, second: OriginSet, match: MatchedPair, key: bytes,
                 hints: list[PairHint], params: MappingParams) -> PairOutcome:
    """The pair's outcome from its hints (distinct claims, see `distinct_claims`) over its candidates
    `match`: the verified one with most support (then least RMS) wins."""
    best: AlignmentResult | None = None
    for hint in hints:
        result = verify_hint(hint, first.seqs, first.positions, second.seqs, second.positions,
                             match.index_a, match.index_b, params)
        if best is None or (result.accepted, result.inliers, -_finite(result.rms_m)) > (
                best.accepted, best.inliers, -_finite(best.rms_m)):
            best = result
    if best is None:
        best = AlignmentResult(False, NO_HINT, match.index_a.size, 0, math.nan, None,
                               np.zeros(match.index_a.size, dtype=bool))
    return _outcome_of(first, second, match, key, best)


def _finite(value: float) -> float:
    return value if math.isfinite(value) else math.inf


def _outcome_of(first: OriginSet, second: OriginSet, match: MatchedPair, key: bytes,
                result: AlignmentResult) -> PairOutcome:
    stats = PairStats(first.origin, second.origin, result.accepted, result.reason, result.candidates,
                      result.inliers, result.rms_m, result.transform, result.false_alarms)
    mask = result.inlier_mask if result.accepted else np.zeros(match.index_a.size, dtype=bool)
    return _outcome(first, second, match, key, stats, mask)


def _outcome(first: OriginSet, second: OriginSet, match: MatchedPair, key: bytes, stats: PairStats,
             mask: np.ndarray) -> PairOutcome:
    return PairOutcome(stats, match, (first.fingerprint, second.fingerprint), key, mask)


def _rounded(values: np.ndarray, scale: float) -> list[int]:
    return [int(v) for v in np.rint(np.asarray(values, dtype=np.float64).reshape(-1) * scale)]


def canonical_encoding(frames: dict[str, OriginFrame], landmarks: list[FusedLandmark],
                       pairs: dict[tuple[str, str], PairStats], params: MappingParams) -> bytes:
    """The result rounded (mm, 1e-6) so float noise cannot split the hash, in one fixed layout.

    A sorted JSON header (parameters, frames, accepted edges), then the fused landmarks in fusion's
    order (by smallest source, itself a function of the set) as little-endian int64 columns: each
    one's frame, its number of sources, every source (origin, seq), every position in mm. Origins are
    numbered by name. JSON for 8000 landmarks cost 23 ms of each rebuild; this costs 11.
    """
    number = {name: k for k, name in enumerate(sorted(frames))}
    header = {
        "v": ENCODING_VERSION,
        "params": [[f.name, str(getattr(params, f.name))] for f in fields(params)],
        "frames": [[o, f.root, f.parent, _rounded(f.root_from_origin.rotation, MICRO),
                    _rounded(f.root_from_origin.translation, MM)] for o, f in sorted(frames.items())],
        "edges": [[a, b, s.inliers] for (a, b), s in sorted(pairs.items()) if s.accepted],
    }
    positions = np.array([lm.position for lm in landmarks], dtype=np.float64).reshape(-1, 3)
    columns = [
        [number[lm.frame] for lm in landmarks],
        [len(lm.sources) for lm in landmarks],
        [value for lm in landmarks for origin, seq in lm.sources for value in (number[origin], seq)],
    ]
    body = b"".join(np.array(column, dtype="<i8").tobytes() for column in columns)
    rounded = np.rint(positions * MM).astype("<i8").tobytes()
    return json.dumps(header, separators=(",", ":"), sort_keys=True).encode() + b"\n" + body + rounded


class SearchStopped(Exception):
    """A search stopped between pairs on request (GlobalMapBuilder.search's `should_stop`)."""


def _never() -> bool:
    return False


class GlobalMapBuilder:
    """Grow-only landmark set with a per-pair cache; `build()` gives the same map as a one-shot build."""

    def __init__(self, params: MappingParams | None = None, searcher: str | None = None,
                 whole_blocks: bool = False) -> None:
        """`whole_blocks` correlates every changed pair's whole block even when top_k=1 (the bench's baseline)."""
        self.params = params or MappingParams()
        self.searcher = searcher
        self._cache = None if whole_blocks or self.params.top_k != 1 else CandidateCache(focus=searcher)
        self._held: dict[str, HeldOrigin] = {}
        self._hints: dict[tuple[str, str], dict[str, PairHint]] = {}  # pair -> publisher -> latest hint
        self._hinted: set[tuple[str, str]] = set()  # pairs whose hints changed since the last build
        self._searched: dict[tuple[str, str], PairOutcome] = {}  # the searcher's own pairs (hint mode)
        self._origin_sets: dict[str, OriginSet] = {}
        self._dirty: set[str] = set()
        self._pairs: dict[tuple[str, str], PairOutcome] = {}
        self._built: GlobalMap | None = None
        self._fused_pairs: frozenset[tuple[str, str]] = frozenset()
        self._assembled_pairs: dict[tuple[str, str], PairOutcome] = {}  # the pairs `_built` was assembled from
        self._origins_changed = False  # an origin's landmarks changed since `_built` was assembled
        self._placement: tuple[bytes, dict[str, OriginFrame], Dropped] | None = None
        self._should_stop: Callable[[], bool] = _never
        self.duplicates = 0
        self.conflicts = 0
        self.pairs_recomputed = 0
        self.pairs_realigned = 0
        self.hints_verified = 0  # claims verified by the last build
        self.over_cap: dict[str, int] = {}

    def add(self, landmarks: Iterable[MapLandmark]) -> int:
        """Take landmarks in any order; returns how many were new. Repeats are counted and ignored.

        Two different records under one (origin, seq) are a peer's fault: counted as a conflict, and the
        smaller encoding kept, so the outcome still does not depend on arrival order.
        """
        by_origin: dict[str, list[MapLandmark]] = {}
        for landmark in landmarks:
            if not isinstance(landmark, MapLandmark):
                raise TypeError(f"expected MapLandmark, got {type(landmark).__name__}")
            by_origin.setdefault(landmark.origin, []).append(landmark)
        return sum(self._add_origin(origin, *_columns([lm.seq for lm in batch],
                                                      [(lm.position, lm.histogram) for lm in batch]))
                   for origin, batch in by_origin.items())

    def add_columns(self, origins: Sequence[str], seqs: Sequence[int], positions: np.ndarray,
                    histograms: np.ndarray) -> int:
        """add() for landmarks given as columns (row i: origins[i], seqs[i], positions[i], histograms[i]),
        each row checked as MapLandmark checks one: a map worker's batch of thousands, with no object per
        landmark (a 50-drone run's 11,487 rows: 2.3x faster than as MapLandmarks, bench_map_rebuilds)."""
        seq_column, positions, histograms = checked_columns(origins, seqs, positions, histograms)
        rows_of: dict[str, list[int]] = {}
        for row, origin in enumerate(origins):
            rows_of.setdefault(origin, []).append(row)
        added = 0
        for origin, rows in rows_of.items():
            index = np.array(rows, dtype=np.int64)
            added += self._add_origin(origin, seq_column[index], positions[index], histograms[index])
        return added

    def _add_origin(self, origin: str, seqs: np.ndarray, positions: np.ndarray, histograms: np.ndarray) -> int:
        """One origin's landmarks (columns) in arrival order, each against what is held or came before it."""
        held = self._held.get(origin) or HeldOrigin.empty()
        at, known = held.where(seqs)
        if not known.any() and np.unique(seqs).size == seqs.size:  # as in flight: every one new, and once
            taken, added = (seqs, positions, histograms), int(seqs.size)
        else:
            rows, added = self._resolved(seqs.tolist(), positions, histograms, held, at.tolist(), known.tolist())
            taken = _columns(rows, rows.values())
        if taken[0].size:
            self._held[origin] = held.merged(*taken)
            self._dirty.add(origin)
        return added

    def _resolved(self, seqs: list[int], positions: np.ndarray, histograms: np.ndarray, held: HeldOrigin,
                  at: list[int], known: list[bool]) -> tuple[dict[int, Row], int]:
        """The rows to store (seq -> row) and how many seqs are new, counting repeats and conflicts;
        `at` and `known` say where each landmark's seq is held."""
        taken: dict[int, Row] = {}
        added = 0
        for row, (seq, index, was_held) in enumerate(zip(seqs, at, known)):
            arriving = (positions[row], histograms[row])
            previous = taken.get(seq) or (held.row(index) if was_held else None)
            if previous is None:
                added += 1
            elif _same_row(previous, arriving):
                self.duplicates += 1
                continue
            else:
                self.conflicts += 1
                if _record_bytes(previous) <= _record_bytes(arriving):
                    continue
            taken[seq] = arriving
        return taken, added

    def add_hints(self, hints: Iterable[PairHint]) -> int:
        """Take pair hints; a publisher's later hint for a pair replaces its earlier one. Returns how many
        were taken: hints from outside the pair (only its two drones search it) or stale ones are not."""
        taken = 0
        for hint in hints:
            if hint.publisher not in hint.pair or not hint.a < hint.b:
                continue
            held = self._hints.setdefault(hint.pair, {})
            previous = held.get(hint.publisher)
            if previous is not None and previous.seq >= hint.seq:
                continue
            held[hint.publisher] = hint
            self._hinted.add(hint.pair)
            taken += 1
        return taken

    def findings(self, limit: int) -> dict[tuple[str, str], tuple[tuple[int, int], ...]]:
        """What the searcher's own search found, per pair it is in: at most `limit` of the inliers'
        (seq_a, seq_b) (the wire's cap on a hint), or () if none."""
        found = {}
        for (a, b), outcome in sorted(self._searched.items()):
            inliers = outcome.inliers
            found[(a, b)] = hint_matches(self._origin_sets[a].seqs[inliers.index_a],
                                         self._origin_sets[b].seqs[inliers.index_b], limit)
        return found

    def search(self, should_stop: Callable[[], bool] | None = None) -> None:
        """The first half of a build: realign the pairs that changed (in hint mode the searcher's own and
        the hinted), so that findings() is current. build() does it too, then assembles the map.

        `should_stop` is asked between pairs; when it says so, SearchStopped is raised and the pairs not
        yet realigned are left changed for the next search (those done stay done: each is cached).
        """
        if not self._dirty and not self._hinted:
            return
        limit = self.params.max_landmarks_per_origin
        for origin in sorted(self._dirty):
            held = self._held[origin]
            self.over_cap[origin] = max(0, len(held) - limit)
            self._origin_sets[origin] = OriginSet.of_columns(origin, held.seqs[:limit], held.positions[:limit],
                                                             held.histograms[:limit])
        dirty, self._dirty = self._dirty, set()
        hinted, self._hinted = self._hinted, set()
        self._origins_changed = self._origins_changed or bool(dirty)
        self.pairs_recomputed = self.pairs_realigned = self.hints_verified = 0
        self._should_stop = should_stop or _never
        try:
            self._search(dirty, hinted)
        except SearchStopped:
            self._dirty |= dirty
            self._hinted |= hinted
            raise
        finally:
            self._should_stop = _never

    def _search(self, dirty: set[str], hinted: set[tuple[str, str]]) -> None:
        names = sorted(self._origin_sets)
        if self._cache is not None:
            self._cache.refresh(self._origin_sets)
        if self.searcher is None:
            for origin in sorted(dirty):
                stale = [other for other in names if other != origin and self._is_stale(origin, other)]
                for first, second, candidates, key in self._candidates(origin, stale):
                    self._realign(first, second, candidates, key)
        else:
            hinted = hinted - self._examine(names, dirty | {origin for pair in hinted for origin in pair})
        for pair in sorted(hinted):
            if pair in self._pairs:  # both sides held and unchanged: verify the new hints on the same candidates
                self._pairs[pair] = self._from_hints(*pair, self._pairs[pair].match, self._pairs[pair].candidate_key)

    def build(self) -> GlobalMap:
        """The map of everything added so far; pairs whose two sides are unchanged come from the cache."""
        self.search()
        fused_pairs = frozenset(self._hints)  # hint mode: the pairs whose matches fusion reads
        assembled = self._assembled_pairs
        if (self._built is not None and not self._origins_changed and fused_pairs == self._fused_pairs
                and self._pairs.keys() == assembled.keys()
                and all(_same_outcome(assembled[key], outcome) for key, outcome in self._pairs.items())):
            return self._built  # a hint that changed no pair's outcome (most republished ones): the same map
        self._fused_pairs = fused_pairs
        self._built = self._assemble(sorted(self._origin_sets))
        self._assembled_pairs = dict(self._pairs)
        self._origins_changed = False
        return self._built

    def _examine(self, names: list[str], touched: set[str]) -> set[tuple[str, str]]:
        """Hint mode: realign the stale pairs among those examined (the searcher's own, and the hinted)
        that have a `touched` origin; the searcher's from its focused cache, the others as whole blocks.
        Returns the pairs realigned."""
        held = set(names)
        stale = sorted({(min(a, b), max(a, b)) for a in touched & held for b in names
                        if a != b and self._examined(a, b) and self._is_stale(a, b)})
        mine = [b if a == self.searcher else a for a, b in stale if self.searcher in (a, b)]
        for first, second, candidates, key in self._candidates(self.searcher, mine):
            self._realign(first, second, candidates, key)
        for a, b in stale:
            if self.searcher not in (a, b):
                self._realign(a, b, *self._block_candidates(a, b))
        return set(stale)

    def _examined(self, a: str, b: str) -> bool:
        """Hint mode: whether the pair's candidates are computed (every agent with the hints does alike)."""
        return self.searcher in (a, b) or (min(a, b), max(a, b)) in self._hints

    def _is_stale(self, a: str, b: str) -> bool:
        """True when the pair's cached outcome was computed from other contents of either side."""
        first, second = (a, b) if a < b else (b, a)
        cached = self._pairs.get((first, second))
        return cached is None or cached.fingerprints != (self._origin_sets[first].fingerprint,
                                                         self._origin_sets[second].fingerprint)

    def _candidates(self, origin: str, others: list[str]) -> Iterator[tuple[str, str, Candidates, bytes]]:
        """Each (first, second, candidates, key) of `origin` with each of `others`; equal keys of a pair mean
        RANSAC would see the same (the cache's versions, or a hash of the matched positions)."""
        params = self.params
        if not others or origin not in self._origin_sets:
            return
        if self._cache is not None:
            yield from self._cache.pairs_of(origin, others, params.min_correlation, params.mutual)
            return
        block = correlations(self._origin_sets[origin].rows, _stack([self._origin_sets[o].rows for o in others]))
        ends = np.cumsum([len(self._origin_sets[o].rows) for o in others]).tolist()
        for other, start, end in zip(others, [0, *ends[:-1]], ends):
            scores = block[:, start:end] if origin < other else block[:, start:end].T
            first, second = (origin, other) if origin < other else (other, origin)
            yield first, second, *scored_candidates(self._origin_sets[first], self._origin_sets[second],
                                                    scores, params)

    def _block_candidates(self, a: str, b: str) -> tuple[Candidates, bytes]:
        """The pair's candidates (and their fingerprint) from its whole correlation block."""
        first, second = self._origin_sets[a], self._origin_sets[b]
        return scored_candidates(first, second, correlations(first.rows, second.rows), self.params)

    def _realign(self, a: str, b: str, candidates: Candidates, key: bytes) -> None:
        """The pair's outcome from its candidates; RANSAC reruns only if `key` differs from the cached one."""
        if self._should_stop():
            raise SearchStopped
        self.pairs_recomputed += 1
        first, second = self._origin_sets[a], self._origin_sets[b]
        if self.searcher is None:
            cached = self._pairs.get((a, b))
            outcome = align_candidates(first, second, candidates, key, self.params, cached)
            self.pairs_realigned += int(cached is None or cached.candidate_key != key)
            self._pairs[(a, b)] = outcome
            return
        if self.searcher in (a, b):
            cached = self._searched.get((a, b))
            searched = align_candidates(first, second, candidates, key, self.params, cached)
            self.pairs_realigned += int(cached is None or cached.candidate_key != key)
            self._searched[(a, b)] = searched
            self._pairs[(a, b)] = self._from_hints(a, b, searched.match, key)
            return
        self._pairs[(a, b)] = self._from_hints(a, b, MatchedPair(a, b, candidates.index_a, candidates.index_b), key)

    def _from_hints(self, a: str, b: str, match: MatchedPair, key: bytes) -> PairOutcome:
        hints = distinct_claims(self._hints.get((a, b), {}).values())
        self.hints_verified += len(hints)
        return verify_hints(self._origin_sets[a], self._origin_sets[b], match, key, hints, self.params)

    def _assemble(self, names: list[str]) -> GlobalMap:
        pairs = {key: outcome.stats for key, outcome in sorted(self._pairs.items())}
        edges = [Edge(s.a, s.b, s.inliers, s.b_from_a, s.reason == WEAK) for s in pairs.values()
                 if s.accepted and s.b_from_a is not None]
        frames, dropped = self._placed(names, edges)
        for key, reason in dropped:
            pairs[key] = replace(pairs[key], accepted=False, reason=reason)
        placed = {name: PlacedOrigin(frames[name].root, self._origin_sets[name].seqs,
                                     frames[name].root_from_origin.apply(self._origin_sets[name].positions))
                  for name in names}
        fused = fuse_landmarks(placed, (self._pairs[key].match for key in pairs
                                        if self.searcher is None or key in self._hints),
                               self.params.fusion_radius_m)
        canonical = canonical_encoding(frames, fused, pairs, self.params)
        digest = hashlib.blake2b(canonical, digest_size=8).hexdigest()
        return GlobalMap(frames, fused, pairs, digest, canonical)


    def _placed(self, names: list[str], edges: list[Edge]) -> tuple[dict[str, OriginFrame], Dropped]:
        """place_and_refine, reused while the origins and the accepted pairs' inliers and transforms are
        unchanged (two hints can end on the same inliers from different fits: the mask alone is not enough)."""
        digest = hashlib.blake2b("\x00".join(names).encode(), digest_size=16)
        for edge in edges:
            outcome = self._pairs[(edge.a, edge.b)]
            digest.update(f"{edge.a}\x00{edge.b}\x00".encode() + outcome.candidate_key
                          + np.packbits(outcome.inlier_mask).tobytes()
                          + edge.b_from_a.rotation.tobytes() + edge.b_from_a.translation.tobytes()
                          + bytes([edge.weak]))
        key = digest.digest()
        if self._placement is None or self._placement[0] != key:
            matches = {(e.a, e.b): self._edge_matches(self._pairs[(e.a, e.b)].inliers) for e in edges}
            self._placement = (key, *place_and_refine(names, edges, matches, self.params.inlier_threshold_m))
        return dict(self._placement[1]), list(self._placement[2])

    def _edge_matches(self, inliers: MatchedPair) -> EdgeMatches:
        return EdgeMatches(inliers.a, inliers.b, self._origin_sets[inliers.a].positions[inliers.index_a],
                           self._origin_sets[inliers.b].positions[inliers.index_b])


def _same_outcome(old: PairOutcome, new: PairOutcome) -> bool:
    """True when the map reads the same from both: statistics bit for bit, transform, candidates, inliers."""
    if old is new:
        return True
    a, b = old.stats, new.stats
    return ((a.accepted, a.reason, a.candidates, a.inliers) == (b.accepted, b.reason, b.candidates, b.inliers)
            and _same_float(a.rms_m, b.rms_m) and _same_float(a.false_alarms, b.false_alarms)
            and _same_transform(a.b_from_a, b.b_from_a) and old.candidate_key == new.candidate_key
            and np.array_equal(old.match.index_a, new.match.index_a)
            and np.array_equal(old.match.index_b, new.match.index_b)
            and np.array_equal(old.inlier_mask, new.inlier_mask))


def _same_float(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def _same_transform(a: RigidTransform | None, b: RigidTransform | None) -> bool:
    if a is None or b is None:
        return a is b
    return np.array_equal(a.rotation, b.rotation) and np.array_equal(a.translation, b.translation)


def _stack(rows: list[HistogramRows]) -> HistogramRows:
    """Several origins' rows as one block, for one correlation product."""
    return rows[0].stacked_after(rows[1:])


def _same_row(a: Row, b: Row) -> bool:
    return np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def _record_bytes(row: Row) -> bytes:
    return row[0].tobytes() + row[1].tobytes()


def build_global_map(landmarks: Iterable[MapLandmark], params: MappingParams | None = None) -> GlobalMap:
    """One-shot build: the same result as any sequence of incremental adds of the same set."""
    builder = GlobalMapBuilder(params)
    builder.add(landmarks)
    return builder.build()
