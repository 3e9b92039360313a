"""Fused landmarks: matches across origins that also land close together after alignment become one."""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from drone_agent.mapping.union_find import UnionFind

LandmarkKey = tuple[str, int]


@dataclass(frozen=True)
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
    """Union-find over matches within `radius_m` in a shared frame; every landmark appears exactly once."""
    sets: UnionFind[LandmarkKey] = UnionFind(
        (origin, int(seq)) for origin, record in placed.items() for seq in record.seqs)
    for match in matches:
        first, second = placed[match.a], placed[match.b]
        if first.frame != second.frame or match.index_a.size == 0:
            continue
        gaps = np.linalg.norm(first.global_positions[match.index_a]
                              - second.global_positions[match.index_b], axis=1)
        for i, j in zip(match.index_a[gaps <= radius_m].tolist(), match.index_b[gaps <= radius_m].tolist()):
            sets.union((match.a, int(first.seqs[i])), (match.b, int(second.seqs[j])))
    row_of = {origin: {int(seq): row for row, seq in enumerate(record.seqs)}
              for origin, record in placed.items()}
    fused = []
    for members in sets.groups().values():
        positions = np.array([placed[o].global_positions[row_of[o][s]] for o, s in members])
        fused.append(FusedLandmark(placed[members[0][0]].frame, positions.mean(axis=0), tuple(members)))
    return fused
