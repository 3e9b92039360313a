"""Fused landmarks: matches across origins that also land close together after alignment become one."""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from drone_agent.mapping.union_find import UnionFind

LandmarkKey = tuple[str, int]


@dataclass(frozen=True, slots=True)
class FusedLandmark:
    """One place seen by one or more origins: mean position in `frame` (a component's root origin)."""

    frame: str
    position: np.ndarray
    sources: tuple[LandmarkKey, ...]


@dataclass(frozen=True)
class PlacedOrigin:
    """An origin's landmarks, sorted by seq, with positions already expressed in the root `frame`."""

    frame: str
    seqs: np.ndarray
    global_positions: np.ndarray


@dataclass(frozen=True)
class MatchedPair:
    """Correspondences found between origins a and b (indices into each PlacedOrigin)."""

    a: str
    b: str
    index_a: np.ndarray
    index_b: np.ndarray


def fuse_landmarks(placed: Mapping[str, PlacedOrigin], matches: Iterable[MatchedPair],
                   radius_m: float) -> list[FusedLandmark]:
    """Union-find over matches within `radius_m` in a shared frame; every landmark appears exactly once.

    Output order: by each fused landmark's smallest (origin, seq), which is also its first source.
    """
    names = sorted(placed)
    offsets = dict(zip(names, np.cumsum([0] + [placed[n].seqs.size for n in names[:-1]]).tolist()))
    keys = [(name, int(seq)) for name in names for seq in placed[name].seqs]
    if not keys:
        return []
    positions = np.concatenate([placed[name].global_positions for name in names])
    frames = [placed[name].frame for name in names for _ in range(placed[name].seqs.size)]
    sets: UnionFind[int] = UnionFind()
    for match in matches:
        first, second = placed[match.a], placed[match.b]
        if first.frame != second.frame or match.index_a.size == 0:
            continue
        close = np.linalg.norm(first.global_positions[match.index_a]
                               - second.global_positions[match.index_b], axis=1) <= radius_m
        for i, j in zip((match.index_a[close] + offsets[match.a]).tolist(),
                        (match.index_b[close] + offsets[match.b]).tolist()):
            sets.union(i, j)
    labels = np.arange(len(keys))
    for representative, members in sets.groups().items():
        labels[members] = representative
    counts = np.bincount(labels, minlength=len(keys))
    sums = np.stack([np.bincount(labels, weights=positions[:, axis], minlength=len(keys)) for axis in range(3)],
                    axis=1)
    means = sums / np.maximum(counts, 1)[:, None]
    order = np.argsort(labels, kind="stable")  # rows by set (a set's label is its smallest row), ascending
    starts = np.flatnonzero(np.r_[True, labels[order][1:] != labels[order][:-1]])
    heads, rows = labels[order[starts]], order.tolist()
    fused = []
    for head, start, end, position in zip(heads.tolist(), starts.tolist(), [*starts[1:].tolist(), len(rows)],
                                          means[heads]):
        sources = (keys[head],) if end - start == 1 else tuple([keys[row] for row in rows[start:end]])
        fused.append(FusedLandmark(frames[head], position, sources))
    return fused
