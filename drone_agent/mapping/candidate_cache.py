"""Top-1 candidates kept up to date as landmarks arrive: each landmark's best match in every other origin.

With top_k=1 a pair's candidates depend only on each row's and each column's first maximum of the
pair's correlation block (np.argmax takes the lowest index, i.e. the lowest seq). So instead of the
blocks, the cache keeps for every landmark and every other origin the best score there and where it
sits, and `refresh` correlates only new rows: every new entry of every block at least once
(correlations() gives the same bits however rows are batched), merged by that first-maximum rule, which
does not care how often an entry is seen. Candidates come out as `candidates_from_scores` finds them
on the whole block, for the cost of what is new.

A cache with a `focus` origin (an agent's own, which searches only its own pairs) keeps just the focus's
pairs: the focus's rows against every other origin and every other row against the focus. The rest is
neither correlated nor kept, so a swarm of N costs each agent 1/N of the all-pairs products, and its
tables grow with the landmarks, not with landmarks x origins.
"""
from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from drone_agent.mapping.correlation import HistogramRows, correlations
from drone_agent.mapping.matching import Candidates

NOWHERE = -1  # the row of "no best yet"; its score is -inf, below any correlation
BLOCK_ENTRIES = 1 << 18  # scores correlated at once: bounds the scratch (a few arrays of 2 MiB)


class HeldOrigin(Protocol):
    """One origin's landmarks sorted by seq (global_map.OriginSet)."""

    @property
    def seqs(self) -> np.ndarray: ...

    @property
    def positions(self) -> np.ndarray: ...

    @property
    def rows(self) -> HistogramRows: ...


class CandidateCache:
    """For every landmark (a row: origins by name, then seqs) and every origin, the best correlation
    there and the row it sits at (a _Bests table: one float64 and one int64 per cell, never a whole
    block; an origin's own column is scratch, never read). With `focus`, only the focus's pairs are
    kept: its rows' bests in every origin, and every row's best in the focus."""

    def __init__(self, block_entries: int = BLOCK_ENTRIES, focus: str | None = None) -> None:
        self.block_entries = block_entries
        self.focus = focus
        self._held: dict[str, HeldOrigin] = {}
        self._column: dict[str, int] = {}
        self._start: dict[str, int] = {}
        self._bests = _Bests.empty(0, 0)  # rows x origins; with a focus, only the focus's rows
        self._toward = _Bests.empty(0, 1)  # with a focus, every row's best in the focus
        self._sizes = self._owner = self._row_start = self._row_size = self._seqs = np.zeros(0, dtype=np.int64)
        self._generation: dict[str, int] = {}  # bumped when an origin's rows are relearnt from scratch
        self._last: dict[tuple[str, str], tuple[bytes, int, int, np.ndarray, np.ndarray]] = {}
        self._versions = 0

    def refresh(self, held: Mapping[str, HeldOrigin]) -> None:
        """Bring every best up to date with `held`; rows that were there before (same seq, histogram and
        position) keep what they had. An origin whose old rows changed or went is relearnt whole."""
        names = sorted(held)
        fresh = {name: self._new_rows(name, held[name]) for name in names}
        if names == sorted(self._held) and not any(mask.any() for mask in fresh.values()):
            self._held = dict(held)
            return
        relearnt = {name for name in names if name in self._held and fresh[name].all()}
        for name in relearnt:
            self._generation[name] = self._generation.get(name, 0) + 1
        self._relay(names, held, fresh, relearnt)
        self._learn(names, np.concatenate([fresh[name] for name in names]))

    @property
    def table_bytes(self) -> int:
        """What the best-score tables hold now."""
        return sum(t.scores.nbytes + t.best.nbytes for t in (self._bests, self._toward))

    def pairs_of(self, origin: str, others: list[str], min_correlation: float,
                 mutual: bool) -> Iterator[tuple[str, str, Candidates, bytes]]:
        """(first, second, candidates, version) of `origin` with each of `others`: the candidates as
        candidates_from_scores(first x second block, min_correlation, 1, mutual) finds them, and a version
        that stays while they are the same landmarks (and neither origin was relearnt), new otherwise."""
        if self.focus is not None and origin != self.focus:
            raise ValueError(f"this cache keeps only {self.focus}'s pairs, not {origin}'s")
        if not others:
            return
        start, size, column = self._start[origin], len(self._held[origin].seqs), self._column[origin]
        columns = np.array([self._column[other] for other in others])
        rank = np.full(len(self._column), len(others))
        rank[columns] = np.arange(len(others))
        if self.focus is None:
            own, into = self._bests.rows(slice(start, start + size)), self._bests.column(column)
        else:
            own, into = self._bests, self._toward.column(0)
        mine = own.scores[:, columns].T
        toward, row = np.nonzero(mine >= min_correlation)
        found_there = own.best[:, columns].T[toward, row]
        theirs = np.flatnonzero((rank[self._owner] < len(others)) & (into.scores >= min_correlation))
        ranks = np.concatenate([toward, rank[self._owner[theirs]]])
        here = np.concatenate([start + row, into.best[theirs]])
        there = np.concatenate([found_there, theirs])
        scores = np.concatenate([mine[toward, row], into.scores[theirs]])
        leads = np.array([origin < other for other in others])[ranks]
        first, second = np.where(leads, here, there), np.where(leads, there, here)
        first_local, second_local = first - self._row_start[first], second - self._row_start[second]
        keys = ranks * (size * int(self._sizes.max())) + first_local * self._row_size[second] + second_local
        order = np.argsort(keys)
        keys = keys[order]
        if mutual:  # in each other's best: found from both sides
            kept = order[np.flatnonzero(keys[1:] == keys[:-1])]
        else:
            distinct = np.ones(keys.size, dtype=bool)
            distinct[1:] = keys[1:] != keys[:-1]
            kept = order[distinct]
        bounds = np.searchsorted(ranks[kept], np.arange(len(others) + 1)).tolist()
        first_local, second_local, scores = first_local[kept], second_local[kept], scores[kept]
        first_seqs, second_seqs = self._seqs[first[kept]], self._seqs[second[kept]]
        for k, other in enumerate(others):
            pair = (origin, other) if origin < other else (other, origin)
            part = slice(bounds[k], bounds[k + 1])
            version = self._version(pair, first_seqs[part], second_seqs[part])
            yield *pair, Candidates(first_local[part], second_local[part], scores[part]), version

    def _new_rows(self, name: str, now: HeldOrigin) -> np.ndarray:
        """True for each of `now`'s rows the cache has not seen; all True when an old row changed or went."""
        before = self._held.get(name)
        if before is now:
            return np.zeros(len(now.seqs), dtype=bool)
        everything = np.ones(len(now.seqs), dtype=bool)
        if before is None:
            return everything
        where = np.minimum(np.searchsorted(now.seqs, before.seqs), len(now.seqs) - 1)
        if (not np.array_equal(now.seqs[where], before.seqs)
                or not np.array_equal(now.rows.histograms[where], before.rows.histograms)
                or not np.array_equal(now.positions[where], before.positions)):
            return everything
        everything[where] = False
        return everything

    def _relay(self, names: list[str], held: Mapping[str, HeldOrigin], fresh: dict[str, np.ndarray],
               relearnt: set[str]) -> None:
        """Lay the tables out for the new rows and origins, keeping every old row's bests (rows renumbered)."""
        sizes = [len(held[name].seqs) for name in names]
        start = dict(zip(names, np.cumsum([0, *sizes[:-1]]).tolist()))
        column = {name: k for k, name in enumerate(names)}
        kept = [name for name in names if name in self._held and name not in relearnt]
        old_rows = {n: self._start[n] + np.arange(len(self._held[n].seqs)) for n in kept}
        new_rows = {n: start[n] + np.flatnonzero(~fresh[n]) for n in kept}
        renumbered = np.full(len(self._owner) + 1, NOWHERE, dtype=np.int64)  # the last is NOWHERE's
        for name in kept:
            renumbered[old_rows[name]] = new_rows[name]
        old_columns, new_columns = [self._column[n] for n in kept], [column[n] for n in kept]
        if self.focus is None:
            every_old, every_new = _joined(old_rows, kept), _joined(new_rows, kept)
            self._bests = self._bests.relaid((sum(sizes), len(names)), (every_old, old_columns),
                                             (every_new, new_columns), renumbered)
        else:
            focus = [self.focus] if self.focus in kept else []
            mine_old = _joined(old_rows, focus) - self._start.get(self.focus, 0)
            mine_new = _joined(new_rows, focus) - start.get(self.focus, 0)
            self._bests = self._bests.relaid((held[self.focus].seqs.size if self.focus in held else 0, len(names)),
                                             (mine_old, old_columns), (mine_new, new_columns), renumbered)
            self._toward = self._toward.relaid((sum(sizes), 1), (_joined(old_rows, kept), [0] if focus else []),
                                               (_joined(new_rows, kept), [0] if focus else []), renumbered)
        self._held, self._column, self._start = dict(held), column, start
        self._sizes = np.array(sizes)
        self._owner = np.repeat(np.arange(len(names)), sizes)
        self._row_start = np.repeat(np.array([start[n] for n in names]), sizes)
        self._row_size = self._sizes[self._owner]
        self._seqs = np.concatenate([held[n].seqs for n in names])

    def _learn(self, names: list[str], is_new: np.ndarray) -> None:
        """Correlate the new rows, a chunk at a time, with every row from the chunk's first on and every old
        row before it: each new entry of every pair's block is then seen (new against new at most twice)."""
        if self.focus is not None:
            self._learn_focus(is_new)
            return
        every = self._held[names[0]].rows.stacked_after([self._held[n].rows for n in names[1:]])
        owner = self._owner
        old_rows = np.flatnonzero(~is_new)
        for chunk in _chunks(np.flatnonzero(is_new), max(1, self.block_entries // len(owner))):
            lead = int(chunk[0])
            others = np.concatenate([old_rows[: np.searchsorted(old_rows, lead)], np.arange(lead, len(owner))])
            block = correlations(every.take(chunk), every.take(others))
            self._fold(self._bests, chunk, owner[others], block, others)
            self._fold(self._bests, others, owner[chunk], block.T, chunk)

    def _learn_focus(self, is_new: np.ndarray) -> None:
        """Correlate only the focus's new entries, one pair at a time from the held rows (never a copy of
        them all): its new rows against all of the other's, the other's new rows against its old ones.
        Each entry is seen exactly once; the focus's side of a block goes into its rows' bests, the other
        side into the bests toward the focus."""
        if self.focus not in self._column:
            return
        focus, first = self._held[self.focus], self._start[self.focus]
        fresh = is_new[first:first + len(focus.seqs)]
        ours_new, ours_old = np.flatnonzero(fresh), np.flatnonzero(~fresh)
        for name, other in self._held.items():
            if name == self.focus:
                continue
            start, size = self._start[name], len(other.seqs)
            theirs_new = np.flatnonzero(is_new[start:start + size])
            for ours, theirs in ((ours_new, np.arange(size)), (ours_old, theirs_new)):
                if ours.size == 0 or theirs.size == 0:  # nothing new between them: copy none of their rows
                    continue
                their_rows = other.rows.take(theirs)
                for chunk in _chunks(ours, max(1, self.block_entries // theirs.size)):
                    block = correlations(focus.rows.take(chunk), their_rows)
                    self._fold(self._bests, chunk, np.full(theirs.size, self._column[name]), block, start + theirs)
                    self._fold(self._toward, start + theirs, np.zeros(chunk.size, dtype=np.int64), block.T,
                               first + chunk)

    @staticmethod
    def _fold(table: _Bests, rows: np.ndarray, owners: np.ndarray, block: np.ndarray, columns: np.ndarray) -> None:
        """Fold a block (`rows` of `table` x global rows `columns`, whose origins are the table's columns
        `owners`, contiguous per origin) into the rows' bests: per origin the highest score, and on a tie
        the lower row (np.argmax's first)."""
        starts = np.flatnonzero(np.r_[True, owners[1:] != owners[:-1]])
        peaks = np.maximum.reduceat(block, starts, axis=1)
        at_peak = np.where(block == np.repeat(peaks, np.diff(np.r_[starts, owners.size]), axis=1),
                           np.arange(owners.size), owners.size)
        found = columns[np.minimum.reduceat(at_peak, starts, axis=1)]
        cells = np.ix_(rows, owners[starts])
        held_scores, held_best = table.scores[cells], table.best[cells]
        better = (peaks > held_scores) | ((peaks == held_scores) & (found < held_best))
        table.scores[cells] = np.where(better, peaks, held_scores)
        table.best[cells] = np.where(better, found, held_best)

    def _version(self, pair: tuple[str, str], seqs_a: np.ndarray, seqs_b: np.ndarray) -> bytes:
        """The pair's last version if these candidate seqs are its last ones, with neither origin relearnt
        since; else a version never given before (a serial: cheaper than hashing what changed)."""
        generations = (self._generation.get(pair[0], 0), self._generation.get(pair[1], 0))
        last = self._last.get(pair)
        if (last is not None and last[1:3] == generations and np.array_equal(last[3], seqs_a)
                and np.array_equal(last[4], seqs_b)):
            return last[0]
        self._versions += 1
        version = self._versions.to_bytes(16, "big")
        self._last[pair] = (version, *generations, seqs_a, seqs_b)
        return version


@dataclass(frozen=True)
class _Bests:
    """For some rows and origins: the best score in the origin (-inf: none yet) and the row it sits at."""

    scores: np.ndarray
    best: np.ndarray

    @classmethod
    def empty(cls, rows: int, columns: int) -> _Bests:
        return cls(np.full((rows, columns), -np.inf), np.full((rows, columns), NOWHERE, dtype=np.int64))

    def rows(self, which: slice) -> _Bests:
        return _Bests(self.scores[which], self.best[which])

    def column(self, which: int) -> _Bests:
        return _Bests(self.scores[:, which], self.best[:, which])

    def relaid(self, shape: tuple[int, int], old: tuple[np.ndarray, list[int]], new: tuple[np.ndarray, list[int]],
               renumbered: np.ndarray) -> _Bests:
        """A table of `shape` with the cells `old` (rows, columns) moved to `new`, their best rows renumbered."""
        table = _Bests.empty(*shape)
        if len(old[0]) and len(old[1]):
            moved = np.ix_(*old)
            table.scores[np.ix_(*new)] = self.scores[moved]
            table.best[np.ix_(*new)] = renumbered[self.best[moved]]
        return table


def _joined(rows: dict[str, np.ndarray], names: list[str]) -> np.ndarray:
    """The rows of `names`, one after the other."""
    return np.concatenate([rows[name] for name in names]) if names else np.zeros(0, dtype=np.int64)


def _chunks(rows: np.ndarray, step: int) -> Iterator[np.ndarray]:
    """`rows` in consecutive pieces of at most `step`."""
    for first in range(0, rows.size, step):
        yield rows[first:first + step]
