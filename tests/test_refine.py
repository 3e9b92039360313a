"""Joint refinement: loops of accepted pairs spread chain errors out, and an irreconcilable pair is dropped."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from drone_agent.mapping.frame_graph import Edge, place_origins
from drone_agent.mapping.refine import (
    INCONSISTENT,
    UNCORROBORATED,
    EdgeMatches,
    _Matches,
    _normal_equations,
    _world,
    place_and_refine,
)
from drone_agent.mapping.transform import RigidTransform

TRUTH = {"a": RigidTransform.identity(), "b": RigidTransform.from_yaw(0.7, np.array([120.0, -40.0, 0.0])),
         "c": RigidTransform.from_yaw(-1.9, np.array([-60.0, 210.0, 0.0])),
         "d": RigidTransform.from_yaw(2.4, np.array([200.0, 90.0, 0.0]))}  # origin_from_world


def matches(rng: np.random.Generator, a: str, b: str, noise_m: float, shift: float = 0.0, count: int = 40
            ) -> EdgeMatches:
    world = np.column_stack([rng.uniform(0, 200, (count, 2)), np.zeros(count)])
    seen_b = world + np.array([shift, 0.0, 0.0]) + np.column_stack([rng.normal(0, noise_m, (count, 2)),
                                                                     np.zeros(count)])
    return EdgeMatches(a, b, TRUTH[a].apply(world), TRUTH[b].apply(seen_b))


def wrong_matches(rng: np.random.Generator, a: str, b: str, wrong: RigidTransform, count: int) -> EdgeMatches:
    """Matches that agree with `wrong` (b_from_a) instead of the truth: another place that looks alike."""
    points_a = TRUTH[a].apply(np.column_stack([rng.uniform(0, 200, (count, 2)), np.zeros(count)]))
    return EdgeMatches(a, b, points_a, wrong.apply(points_a))


def b_from_a(a: str, b: str, yaw_error_deg: float = 0.0, shift: float = 0.0) -> RigidTransform:
    truth = TRUTH[b].compose(RigidTransform(np.eye(3), np.array([shift, 0.0, 0.0]))).compose(TRUTH[a].inverse())
    return RigidTransform.from_yaw(math.radians(yaw_error_deg), np.zeros(3)).compose(truth)


def errors(frames: dict, name: str) -> tuple[float, float]:  # type: ignore[type-arg]
    true = TRUTH["a"].compose(TRUTH[name].inverse())
    found = frames[name].root_from_origin
    return math.degrees(abs(math.remainder(found.yaw - true.yaw, math.tau))), float(
        np.linalg.norm(found.translation - true.translation))


def test_a_loop_corrects_the_chain_the_tree_took() -> None:
    rng = np.random.default_rng(1)
    edges = [Edge("a", "b", 40, b_from_a("a", "b", 1.5)), Edge("b", "c", 40, b_from_a("b", "c", 1.5)),
             Edge("a", "c", 39, b_from_a("a", "c"))]
    found = {(e.a, e.b): matches(rng, e.a, e.b, 0.5) for e in edges}
    tree = place_origins("abc", edges)
    refined, dropped = place_and_refine("abc", edges, found, tolerance_m=8.0)
    assert dropped == []
    for name in "bc":
        assert errors(refined, name)[0] < 0.2 and errors(refined, name)[1] < 1.0
    assert errors(tree, "b")[0] > 1.0


def test_a_tree_keeps_its_frames_and_an_irreconcilable_pair_is_dropped() -> None:
    rng = np.random.default_rng(2)
    chain = [Edge("a", "b", 40, b_from_a("a", "b")), Edge("b", "c", 40, b_from_a("b", "c"))]
    found = {(e.a, e.b): matches(rng, e.a, e.b, 0.5) for e in chain}
    frames, dropped = place_and_refine("abc", chain, found, tolerance_m=8.0)
    tree = place_origins("abc", chain)
    assert dropped == [] and all(np.array_equal(frames[n].root_from_origin.translation,
                                                tree[n].root_from_origin.translation) for n in "abc")
    wrong = Edge("a", "c", 60, b_from_a("a", "c", shift=60.0))
    found[("a", "c")] = matches(rng, "a", "c", 0.5, shift=60.0)
    frames, dropped = place_and_refine("abc", chain + [wrong], found, tolerance_m=8.0)
    assert dropped == [(("a", "c"), INCONSISTENT)]
    assert errors(frames, "c")[1] < 1.0


def test_a_pair_hundreds_of_metres_off_is_the_one_dropped_not_the_right_ones_it_drags() -> None:
    """Two origins (c, d) joined to two others by two right pairs and one wrong one (77 deg and 500 m
    off, as a look-alike place gives; inliers as in a 50-drone run's case): the wrong one is dropped
    and c and d are placed right. (Uniform synthetic matches do not fool plain least squares: the
    recorded case below does.)"""
    rng = np.random.default_rng(6)
    right = [Edge("a", "b", 60, b_from_a("a", "b")), Edge("c", "d", 41, b_from_a("c", "d")),
             Edge("a", "c", 35, b_from_a("a", "c")), Edge("b", "c", 29, b_from_a("b", "c"))]
    found = {(e.a, e.b): matches(rng, e.a, e.b, 2.0, count=e.weight) for e in right}
    off = RigidTransform.from_yaw(math.radians(77.0), np.array([500.0, 40.0, 0.0])).compose(b_from_a("b", "d"))
    found[("b", "d")] = wrong_matches(rng, "b", "d", off, count=21)
    frames, dropped = place_and_refine("abcd", right + [Edge("b", "d", 21, off)], found, tolerance_m=8.0)
    assert dropped == [(("b", "d"), INCONSISTENT)]
    for name in "bcd":
        assert errors(frames, name)[0] < 0.5 and errors(frames, name)[1] < 2.0, name


def test_a_weak_pair_between_two_groups_stays_only_on_a_loop_that_checks_it() -> None:
    """A weak pair (a loose heading) joining a-b to c-d is dropped and c-d left out; where another pair
    closes a loop through it, the joint fit checks it and it places c and d."""
    rng = np.random.default_rng(4)
    strong = [Edge("a", "b", 40, b_from_a("a", "b")), Edge("c", "d", 40, b_from_a("c", "d"))]
    weak_bc = Edge("b", "c", 40, b_from_a("b", "c", 2.0), weak=True)
    found = {(e.a, e.b): matches(rng, e.a, e.b, 0.5) for e in (*strong, weak_bc)}
    frames, dropped = place_and_refine("abcd", [*strong, weak_bc], found, tolerance_m=8.0)
    assert dropped == [(("b", "c"), UNCORROBORATED)]
    assert frames["c"].root == frames["d"].root == "c" and frames["b"].root == "a"
    weak_ad = Edge("a", "d", 30, b_from_a("a", "d", -2.0), weak=True)
    found[("a", "d")] = matches(rng, "a", "d", 0.5)
    frames, dropped = place_and_refine("abcd", [*strong, weak_bc, weak_ad], found, tolerance_m=8.0)
    assert dropped == [] and frames["c"].root == frames["d"].root == "a"
    for name in "cd":
        assert errors(frames, name)[0] < 0.2 and errors(frames, name)[1] < 1.0, name


def test_a_weak_pair_that_is_its_origins_only_pair_places_that_origin() -> None:
    """c has no pair but the weak b-c: it is placed through it (its heading as loose as the pair's),
    and a and b stay where their own pair puts them."""
    rng = np.random.default_rng(4)
    strong = Edge("a", "b", 40, b_from_a("a", "b"))
    weak_bc = Edge("b", "c", 40, b_from_a("b", "c", 1.2), weak=True)
    found = {(e.a, e.b): matches(rng, e.a, e.b, 0.5) for e in (strong, weak_bc)}
    frames, dropped = place_and_refine("abc", [strong, weak_bc], found, tolerance_m=8.0)
    assert dropped == [] and frames["c"].root == frames["b"].root == "a"
    assert errors(frames, "b")[0] < 0.2 and abs(errors(frames, "c")[0] - 1.2) < 0.2


def test_other_places_among_a_pairs_inliers_do_not_pull_the_frames() -> None:
    """A fifth of each pair's inliers are another place 5-7 m away, all on one side (within the 8 m
    threshold, as on repeated ground): the robust refit keeps the frames within 0.2 deg and 1 m."""
    rng = np.random.default_rng(3)
    edges = [Edge("a", "b", 40, b_from_a("a", "b", 1.0)), Edge("b", "c", 40, b_from_a("b", "c", -1.0)),
             Edge("a", "c", 40, b_from_a("a", "c", 0.5))]
    found = {}
    for edge in edges:
        clean = matches(rng, edge.a, edge.b, 0.5)
        points_b = clean.points_b.copy()
        far = rng.choice(40, size=8, replace=False)
        away = rng.uniform(5.0, 7.0, size=(8, 1)) * np.array([[0.6, 0.8, 0.0]])
        points_b[far] += away @ TRUTH[edge.b].rotation.T  # the same way off in the world
        found[(edge.a, edge.b)] = EdgeMatches(edge.a, edge.b, clean.points_a, points_b)
    refined, dropped = place_and_refine("abc", edges, found, tolerance_m=8.0)
    assert dropped == []
    for name in "bc":
        yaw_error, shift_error = errors(refined, name)
        assert yaw_error < 0.2 and shift_error < 1.0, (name, yaw_error, shift_error)


def test_the_normal_equations_are_those_of_the_whole_jacobian() -> None:
    """Summed per edge, the Gauss-Newton system equals J'WJ and J'Wr of every match's own rows."""
    rng = np.random.default_rng(7)
    edges = [matches(rng, a, b, 0.5) for a, b in (("a", "b"), ("b", "c"), ("a", "c"))]
    edges.append(EdgeMatches("b", "c", np.zeros((0, 3)), np.zeros((0, 3))))  # an edge with no matches
    slot = {"a": 0, "b": 1, "c": 2}
    state = rng.normal(0.0, [0.3, 20.0, 20.0], (3, 3))
    stack = _Matches.of(slot, edges)
    residual = _world(state, stack.slot_a, stack.points_a) - _world(state, stack.slot_b, stack.points_b)
    weight = rng.uniform(0.2, 1.0, residual.shape[0])
    normal, gradient = _normal_equations(stack, residual, weight, state)
    rows = []
    for k in range(residual.shape[0]):  # each match's 2x9 Jacobian, written out
        jacobian = np.zeros((2, 9))
        for slot_k, points, sign in ((stack.slot_a[k], stack.points_a, 1.0), (stack.slot_b[k], stack.points_b, -1.0)):
            yaw = state[slot_k, 0]
            u = -math.sin(yaw) * points[k, 0] - math.cos(yaw) * points[k, 1]
            v = math.cos(yaw) * points[k, 0] - math.sin(yaw) * points[k, 1]
            jacobian[:, 3 * slot_k:3 * slot_k + 3] += sign * np.array([[u, 1.0, 0.0], [v, 0.0, 1.0]])
        rows.append(jacobian)
    whole = np.concatenate(rows)
    w = np.repeat(weight, 2)
    expected = whole.T @ (w[:, None] * whole)
    assert np.allclose(normal.transpose(0, 2, 1, 3).reshape(9, 9), expected)
    assert np.allclose(gradient.reshape(-1), whole.T @ (w * residual.reshape(-1)))


def test_a_recorded_pair_565_m_off_is_dropped_not_the_three_right_pairs_it_dragged() -> None:
    """Every accepted pair of a 50-drone run (tests/data/refine_gross_pair.npz: ids, inliers, transforms
    and inlier matches to 0.1 m), one of them a look-alike 76 deg and 565 m off: plain least squares
    gave it a smaller RMS than three right pairs, which were dropped in its place."""
    data = np.load(Path(__file__).parent / "data" / "refine_gross_pair.npz")
    ends = np.cumsum(data["counts"])
    edges, found = [], {}
    for k, (a, b) in enumerate(zip(data["a"].tolist(), data["b"].tolist())):
        yaw, *translation = data["poses"][k]
        edges.append(Edge(a, b, int(data["weights"][k]), RigidTransform.from_yaw(float(yaw), np.array(translation)),
                          bool(data["weak"][k])))
        rows = slice(int(ends[k] - data["counts"][k]), int(ends[k]))
        found[(a, b)] = EdgeMatches(a, b, *(np.column_stack([data[side][rows] / 10.0, np.zeros(data["counts"][k])])
                                            for side in ("points_a", "points_b")))
    names = sorted({e.a for e in edges} | {e.b for e in edges})
    frames, dropped = place_and_refine(names, edges, found, tolerance_m=8.0)
    assert dropped == [(("d006", "d048"), INCONSISTENT)]
    assert {frames[name].root for name in names} == {"d000"}
