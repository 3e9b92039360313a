"""Fusion: matched and close landmarks become one with all their sources; others stay single."""
from __future__ import annotations

import numpy as np

from drone_agent.mapping.fusion import MatchedPair, PlacedOrigin, fuse_landmarks
from drone_agent.mapping.union_find import UnionFind


def placed(frame: str, seqs: list[int], points: list[list[float]]) -> PlacedOrigin:
    return PlacedOrigin(frame, np.array(seqs), np.array(points, dtype=np.float64))


def test_close_matches_fuse_across_three_origins_and_far_ones_do_not() -> None:
    origins = {
        "a": placed("a", [0, 1], [[0, 0, 0], [100, 0, 0]]),
        "b": placed("a", [5, 6], [[1, 0, 0], [140, 0, 0]]),
        "c": placed("a", [2], [[0, 1, 0]]),
    }
    matches = [MatchedPair("a", "b", np.array([0, 1]), np.array([0, 1])),
               MatchedPair("b", "c", np.array([0]), np.array([0]))]
    fused = fuse_landmarks(origins, matches, radius_m=3.0)
    by_sources = {lm.sources: lm for lm in fused}
    assert set(by_sources) == {(("a", 0), ("b", 5), ("c", 2)), (("a", 1),), (("b", 6),)}
    assert np.allclose(by_sources[(("a", 0), ("b", 5), ("c", 2))].position, [1 / 3, 1 / 3, 0])
    assert [lm.sources[0] for lm in fused] == sorted(lm.sources[0] for lm in fused)


def test_origins_in_different_frames_never_fuse() -> None:
    origins = {"a": placed("a", [0], [[0, 0, 0]]), "z": placed("z", [0], [[0, 0, 0]])}
    fused = fuse_landmarks(origins, [MatchedPair("a", "z", np.array([0]), np.array([0]))], radius_m=3.0)
    assert len(fused) == 2 and {lm.frame for lm in fused} == {"a", "z"}


def test_union_find_representative_is_the_smallest_whatever_the_order() -> None:
    for order in ([(5, 3), (3, 9), (9, 1)], [(9, 1), (5, 3), (3, 9)]):
        sets: UnionFind[int] = UnionFind()
        for first, second in order:
            sets.union(first, second)
        assert sets.groups() == {1: [1, 3, 5, 9]}
    assert not sets.union(1, 9)
