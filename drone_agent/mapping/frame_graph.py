"""Origins as a graph of accepted pairwise transforms: strongest chains place every origin in one frame.

Per connected component, a maximum-weight spanning tree (weight = inliers, ties broken by ids; weak
edges only where no other edge joins the two sides) is walked from the component's smallest origin id,
composing transforms along the tree.
"""
from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from drone_agent.mapping.transform import RigidTransform
from drone_agent.mapping.union_find import UnionFind


@dataclass(frozen=True)
class Edge:
    """An accepted alignment between origins a < b: points of a map into b's frame by `b_from_a`.

    A weak edge pins the heading down loosely (its matches lie along a line, such as a shared edge of
    two areas): it is trusted only on a loop of accepted edges, or as a leaf's one edge (see bridges)."""

    a: str
    b: str
    weight: int
    b_from_a: RigidTransform
    weak: bool = False

    def __post_init__(self) -> None:
        if not self.a < self.b:
            raise ValueError(f"edge origins must be ordered a < b, got {self.a!r}, {self.b!r}")


@dataclass(frozen=True)
class OriginFrame:
    """Where one origin sits: its component's reference origin and root_from_origin (B = R·A + T)."""

    origin: str
    root: str
    root_from_origin: RigidTransform
    parent: str | None


def spanning_tree(origins: Iterable[str], edges: Iterable[Edge]) -> list[Edge]:
    """Kruskal: strong edges before weak ones, each by weight, highest first; equal weights in (a, b) order."""
    sets: UnionFind[str] = UnionFind(origins)
    tree = []
    for edge in sorted(edges, key=lambda e: (e.weak, -e.weight, e.a, e.b)):
        if sets.union(edge.a, edge.b):
            tree.append(edge)
    return tree


def bridges(origins: Iterable[str], edges: Sequence[Edge]) -> list[Edge]:
    """The weak edges on no loop that join two origins which have other edges as well: without one of
    them, two groups would not be joined at all, and a loose heading would turn one group against the other.

    A weak edge that is an origin's only edge is not one: its loose heading can misplace that origin
    alone, which would otherwise stay out of the map. Rebuilt offline from 34 swarm-sim runs' records
    (tools/eval_run_merge.py), that aligned 5 more origins: 3 within 2.6 deg and 4.6 m, and 2 in a run
    whose map was poor anyway (0.95 deg and 9 m, 1.9 deg and 20 m); no other frame moved by 0.001 deg.
    """
    names = sorted(set(origins))
    degree = Counter(name for edge in edges for name in (edge.a, edge.b))
    found = []
    for edge in edges:
        if not edge.weak or degree[edge.a] == 1 or degree[edge.b] == 1:
            continue
        sets: UnionFind[str] = UnionFind(names)
        for other in edges:
            if other is not edge:
                sets.union(other.a, other.b)
        if sets.find(edge.a) != sets.find(edge.b):
            found.append(edge)
    return found


def place_origins(origins: Iterable[str], edges: Iterable[Edge]) -> dict[str, OriginFrame]:
    """Every origin's frame expressed in the frame of the smallest origin id of its component."""
    names = sorted(set(origins))
    neighbours: dict[str, list[tuple[str, RigidTransform]]] = {name: [] for name in names}
    for edge in spanning_tree(names, edges):
        neighbours[edge.b].append((edge.a, edge.b_from_a))
        neighbours[edge.a].append((edge.b, edge.b_from_a.inverse()))
    placed: dict[str, OriginFrame] = {}
    for root in names:
        if root in placed:
            continue
        placed[root] = OriginFrame(root, root, RigidTransform.identity(), None)
        queue = deque([root])
        while queue:
            parent = queue.popleft()
            parent_frame = placed[parent].root_from_origin
            for child, parent_from_child in sorted(neighbours[parent], key=lambda item: item[0]):
                if child not in placed:
                    placed[child] = OriginFrame(child, root, parent_frame.compose(parent_from_child), parent)
                    queue.append(child)
    return placed
