"""Frame graph: strongest chains, smallest id as reference, origins never linked stay apart."""
from __future__ import annotations

import numpy as np
import pytest

from drone_agent.mapping.frame_graph import Edge, bridges, place_origins, spanning_tree
from drone_agent.mapping.synthetic import random_pose
from drone_agent.mapping.transform import RigidTransform


def edge(truth: dict[str, RigidTransform], a: str, b: str, weight: int) -> Edge:
    """b_from_a implied by world_from_origin truths."""
    return Edge(a, b, weight, truth[b].inverse().compose(truth[a]))


def test_chain_places_every_origin_in_the_smallest_ids_frame() -> None:
    rng = np.random.default_rng(1)
    truth = {name: random_pose(rng, 200.0) for name in ("a", "b", "c", "d")}
    placed = place_origins(truth, [edge(truth, "a", "b", 9), edge(truth, "b", "c", 5), edge(truth, "c", "d", 7)])
    probe = rng.uniform(-50, 50, (4, 3))
    for name in truth:
        assert placed[name].root == "a"
        expected = truth["a"].inverse().compose(truth[name]).apply(probe)
        assert np.allclose(placed[name].root_from_origin.apply(probe), expected, atol=1e-9)
    assert placed["d"].parent == "c" and placed["a"].parent is None


def test_maximum_weight_tree_prefers_strong_edges_whatever_the_order() -> None:
    rng = np.random.default_rng(2)
    truth = {name: random_pose(rng, 100.0) for name in ("a", "b", "c")}
    weak_wrong = Edge("a", "c", 4, RigidTransform.from_yaw(1.0, np.array([500.0, 0.0, 0.0])))
    edges = [edge(truth, "a", "b", 30), edge(truth, "b", "c", 25), weak_wrong]
    for order in (edges, edges[::-1], [edges[1], edges[2], edges[0]]):
        tree = spanning_tree(truth, order)
        assert [(e.a, e.b) for e in tree] == [("a", "b"), ("b", "c")]
        placed = place_origins(truth, order)
        assert placed["c"].parent == "b"


def test_disconnected_components_keep_their_own_reference() -> None:
    rng = np.random.default_rng(3)
    truth = {name: random_pose(rng, 100.0) for name in ("m", "n", "x", "y", "z")}
    placed = place_origins(truth, [edge(truth, "n", "y", 8), edge(truth, "m", "z", 6)])
    assert {name: placed[name].root for name in truth} == {"m": "m", "z": "m", "n": "n", "y": "n", "x": "x"}
    assert np.allclose(placed["x"].root_from_origin.rotation, np.eye(3))


def test_edges_must_be_ordered() -> None:
    with pytest.raises(ValueError):
        Edge("b", "a", 5, RigidTransform.identity())


def test_weak_edges_join_the_tree_only_where_no_strong_edge_does() -> None:
    """A weak edge with more inliers still loses to a strong one that joins the same two sides."""
    edges = [Edge("a", "b", 50, RigidTransform.identity(), weak=True), Edge("a", "c", 10, RigidTransform.identity()),
             Edge("b", "c", 10, RigidTransform.identity()), Edge("c", "d", 90, RigidTransform.identity(), weak=True)]
    tree = {(e.a, e.b) for e in spanning_tree("abcd", edges)}
    assert tree == {("a", "c"), ("b", "c"), ("c", "d")}


def test_bridges_are_the_weak_edges_on_no_loop_between_origins_with_other_edges() -> None:
    """c-d joins two groups; e-f and g-h are f's, g's and h's only edges: a leaf's loose heading misplaces
    only that leaf."""
    joins = [("a", "b", True), ("b", "c", False), ("a", "c", True), ("c", "d", True), ("d", "e", False),
             ("e", "f", True), ("g", "h", True)]
    edges = [Edge(a, b, 5, RigidTransform.identity(), weak=weak) for a, b, weak in joins]
    assert [(e.a, e.b) for e in bridges("abcdefgh", edges)] == [("c", "d")]
