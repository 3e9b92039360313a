"""Joint 4-DoF refinement of a component's frames over every accepted pair's inlier matches.

The spanning tree places each origin through one chain, so chain errors add up; where accepted pairs
close loops, a least-squares fit of all frames to all inlier matches at once spreads them out. A pair
that the joint fit cannot reconcile with the others (a wrong transform that passed its own test) is
dropped, worst first, and the fit is redone without it; so is a weak pair on no loop between two
groups, which nothing could check (see frame_graph.bridges). Pure and deterministic: sorted inputs only.

Which pairs to drop is decided by plain least squares, which spreads a wrong pair's pull over the
others so that the wrong one stands out, unless a pair is grossly off (see GROSS_FACTOR). The frames
returned are then refitted robustly (iteratively reweighted, Cauchy weights of scale ROBUST_SCALE_M):
two drones' landmarks of one place sit a few metres apart, and a fifth of the inliers an 8 m
threshold admits are not the same place at all; plain least squares let those pull the frames' yaw.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from drone_agent.mapping.frame_graph import Edge, OriginFrame, bridges, place_origins
from drone_agent.mapping.transform import RigidTransform, yaw_rotation

GAUSS_NEWTON_ROUNDS = 20
# Cauchy scale of the joint fit, metres. Rebuilt offline (tools/eval_run_merge.py) from the records of
# runs of 5, 5, 10 and 25 drones, the worst frame's yaw error against plain least squares: 1.07/1.05/
# 1.02/1.01 -> 0.74/0.75/0.90/0.92 deg; over seven 50-drone runs, frames off by over 5 deg or 10 m
# 31 -> 27 and the median yaw error lower in six (the worst frame's moved either way). 4 m and 2 m
# did about as well then. Since landmarks lie at the novelty in their bins (perception/detector.py),
# two of one place sit closer, and 2 m beats 3 m offline (tools/eval_sim_merge.py, 120 s at 3 fps,
# seeds 1-3): the worst frame's translation lower in 10 of 11 fleets of 5-50 drones (50 drones: 5.54/
# 3.39/3.03 -> 4.66/2.85/2.82 m), its yaw in 8 (50 drones: 1.05/0.89/0.69 -> 0.97/0.82/0.70 deg).
ROBUST_SCALE_M = 2.0
# Where plain least squares leave a pair over GROSS_FACTOR tolerances off, they may have spread a
# wrong pair's pull over right ones: in one 50-drone run a pair 565 m off came out with a smaller RMS
# than three right pairs it had dragged along, and those were dropped in its place. A robust fit then
# decides: from the plain one, narrowing to ROBUST_SCALE_M (graduated non-convexity: started at 3 m
# from the chains' frames, a wrong pair in the spanning tree would hold its origin where it put it),
# and a pair still that far off is dropped first. Only then do plain least squares decide.
GROSS_FACTOR = 3.0
NARROWING_SCALES_M = (300.0, 100.0, 30.0, 10.0, ROBUST_SCALE_M)
NARROWING_ROUNDS = 3  # per scale before the last: enough to change basins, not to converge
INCONSISTENT = "inconsistent"  # accepted alone, but irreconcilable with the other pairs' matches
UNCORROBORATED = "uncorroborated"  # weak, joining two groups, on no loop of accepted pairs that could check it
Dropped = list[tuple[tuple[str, str], str]]


@dataclass(frozen=True)
class EdgeMatches:
    """An accepted pair's inlier matches: points of a and of b, each in its own origin's frame."""

    a: str
    b: str
    points_a: np.ndarray
    points_b: np.ndarray


def _yaw_and_xy(transform: RigidTransform) -> np.ndarray:
    return np.array([transform.yaw, float(transform.translation[0]), float(transform.translation[1])])


def _world(state: np.ndarray, index: int | np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (n, >= 2) from origin `index`'s frame (one, or one per point) into the root's, (n, 2)."""
    yaw, x, y = state[index].T
    c, s = np.cos(yaw), np.sin(yaw)
    return np.column_stack([c * points[:, 0] - s * points[:, 1] + x, s * points[:, 0] + c * points[:, 1] + y])


@dataclass(frozen=True)
class _Matches:
    """Every edge's matches in one stack, edge after edge: the slots of both origins of each match, its
    points, and where each edge's matches start (an edge with none is left out)."""

    slot_a: np.ndarray
    slot_b: np.ndarray
    points_a: np.ndarray
    points_b: np.ndarray
    edge_a: np.ndarray
    edge_b: np.ndarray
    starts: np.ndarray

    @classmethod
    def of(cls, slot: Mapping[str, int], edges: Sequence[EdgeMatches]) -> _Matches:
        edges = [e for e in edges if e.points_a.shape[0]]
        counts = [e.points_a.shape[0] for e in edges]
        edge_a = np.array([slot[e.a] for e in edges], dtype=np.int64)
        edge_b = np.array([slot[e.b] for e in edges], dtype=np.int64)
        return cls(np.repeat(edge_a, counts), np.repeat(edge_b, counts),
                   np.concatenate([e.points_a[:, :2] for e in edges]),
                   np.concatenate([e.points_b[:, :2] for e in edges]),
                   edge_a, edge_b, np.cumsum([0, *counts[:-1]]))


def _yaw_derivative(state: np.ndarray, slots: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d(world x, world y) / d(yaw) of each point under its origin's yaw (d/dx and d/dy are 1 and 0)."""
    c, s = np.cos(state[slots, 0]), np.sin(state[slots, 0])
    return -s * points[:, 0] - c * points[:, 1], c * points[:, 0] - s * points[:, 1]


def _normal_equations(stack: _Matches, residual: np.ndarray, weight: np.ndarray, state: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss-Newton normal matrix (origins x origins blocks of 3x3) and gradient of all matches.

    A match's Jacobian is J_a = [[u_a, 1, 0], [v_a, 0, 1]] for its first origin (u, v the yaw
    derivative) and -J_b for its second, so an edge adds w J_a'J_a to block (a, a), w J_b'J_b to
    (b, b), -w J_a'J_b to (a, b) and its transpose to (b, a). Those need only eight weighted sums per
    edge, and the gradient four: one reduction over every match, then a few blocks per edge."""
    ua, va = _yaw_derivative(state, stack.slot_a, stack.points_a)
    ub, vb = _yaw_derivative(state, stack.slot_b, stack.points_b)
    rx, ry = residual[:, 0], residual[:, 1]
    terms = np.stack([np.ones_like(ua), ua, va, ub, vb, ua * ua + va * va, ub * ub + vb * vb, ua * ub + va * vb,
                      ua * rx + va * ry, ub * rx + vb * ry, rx, ry], axis=1) * weight[:, None]
    w, sua, sva, sub, svb, saa, sbb, sab, ga, gb, gx, gy = np.add.reduceat(terms, stack.starts, axis=0).T
    zero = np.zeros_like(w)

    def block(corner: np.ndarray, row: tuple[np.ndarray, np.ndarray], column: tuple[np.ndarray, np.ndarray]
              ) -> np.ndarray:
        return np.stack([np.stack([corner, *column], axis=1), np.stack([row[0], w, zero], axis=1),
                         np.stack([row[1], zero, w], axis=1)], axis=1)

    origins = state.shape[0]
    normal = np.zeros((origins, origins, 3, 3))
    cross = block(sab, (sub, svb), (sua, sva))  # J_a'J_b summed: its first row is a's, first column b's
    np.add.at(normal, (stack.edge_a, stack.edge_a), block(saa, (sua, sva), (sua, sva)))
    np.add.at(normal, (stack.edge_b, stack.edge_b), block(sbb, (sub, svb), (sub, svb)))
    np.add.at(normal, (stack.edge_a, stack.edge_b), -cross)
    np.add.at(normal, (stack.edge_b, stack.edge_a), -cross.transpose(0, 2, 1))
    gradient = np.zeros((origins, 3))
    np.add.at(gradient, stack.edge_a, np.stack([ga, gx, gy], axis=1))
    np.add.at(gradient, stack.edge_b, -np.stack([gb, gx, gy], axis=1))
    return normal, gradient


def _solve(state: np.ndarray, slot: Mapping[str, int], edges: Sequence[EdgeMatches],
           scale_m: float | None, rounds: int = GAUSS_NEWTON_ROUNDS) -> np.ndarray:
    """Gauss-Newton on (yaw, x, y) of every origin but the root (slot 0 stays put). With `scale_m`,
    each round weighs every match by 1 / (1 + (r / scale_m)^2) at its current gap r."""
    if not any(edge.points_a.shape[0] for edge in edges):
        return state  # nothing to fit: the frames stay where the chains put them
    stack = _Matches.of(slot, edges)
    unknowns = 3 * (state.shape[0] - 1)
    for _ in range(rounds):
        residual = _world(state, stack.slot_a, stack.points_a) - _world(state, stack.slot_b, stack.points_b)
        weight = (np.ones(residual.shape[0]) if scale_m is None
                  else 1.0 / (1.0 + np.sum(residual ** 2, axis=1) / scale_m ** 2))
        normal, gradient = _normal_equations(stack, residual, weight, state)
        step = _step(normal[1:, 1:].transpose(0, 2, 1, 3).reshape(unknowns, unknowns), -gradient[1:].reshape(-1))
        state = state.copy()
        state[1:] += step.reshape(-1, 3)
        if float(np.max(np.abs(step))) < 1e-9:
            break
    return state


def _step(normal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """The Gauss-Newton step: a direct solve of the normal equations (a placement at 50 origins solves
    ~17 of 147 unknowns each round; lstsq's SVD took 3.9 ms a solve, this 0.2), least squares only when
    they are singular (an origin whose matches all sit at one point leaves its yaw free)."""
    try:
        return np.linalg.solve(normal, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(normal, rhs, rcond=None)[0]


def edge_rms(state: np.ndarray, slot: Mapping[str, int], edge: EdgeMatches) -> float:
    """RMS horizontal disagreement of one pair's inlier matches under the joint frames."""
    gap = _world(state, slot[edge.a], edge.points_a) - _world(state, slot[edge.b], edge.points_b)
    return float(np.sqrt(np.mean(np.sum(gap ** 2, axis=1))))


def _refined(frames: Mapping[str, OriginFrame], members: Sequence[str], edges: Sequence[EdgeMatches],
             scales: Sequence[float | None]) -> tuple[dict[str, OriginFrame], list[float]]:
    """One component's frames fitted to all its edges at once, starting from `frames`, a fit
    per scale in turn (None: plain least squares; NARROWING_ROUNDS at each but the last), and each
    edge's RMS under the last fit."""
    names = sorted(members)
    slot = {name: i for i, name in enumerate(names)}
    state = np.array([_yaw_and_xy(frames[name].root_from_origin) for name in names])
    for scale_m in scales[:-1]:
        state = _solve(state, slot, edges, scale_m, NARROWING_ROUNDS)
    state = _solve(state, slot, edges, scales[-1])
    refined = {}
    for name in names:
        yaw, x, y = state[slot[name]]
        z = float(frames[name].root_from_origin.translation[2])
        transform = RigidTransform(yaw_rotation(float(yaw)), np.array([x, y, z]))
        refined[name] = OriginFrame(name, frames[name].root, transform, frames[name].parent)
    return refined, [edge_rms(state, slot, edge) for edge in edges]


def place_and_refine(names: Sequence[str], edges: Sequence[Edge], matches: Mapping[tuple[str, str], EdgeMatches],
                     tolerance_m: float) -> tuple[dict[str, OriginFrame], Dropped]:
    """Frames along the strongest chains, refined jointly where accepted pairs close loops.

    A weak pair on no loop between two groups is dropped first (UNCORROBORATED). Then the worst pair that cannot be
    reconciled with the others (INCONSISTENT): one grossly off (GROSS_FACTOR), else the one whose RMS
    under plain least squares most exceeds `tolerance_m`; the origins are placed again without it,
    and so on. Once every pair is reconciled, the frames are refitted robustly. Components whose
    edges form a tree keep the tree's frames. Returns the frames and the dropped pairs with their
    reasons, in order.
    """
    kept = sorted(edges, key=lambda e: (e.a, e.b))
    dropped: Dropped = []
    while True:
        lone = {(e.a, e.b) for e in bridges(names, kept)}
        dropped.extend((pair, UNCORROBORATED) for pair in sorted(lone))
        kept = [e for e in kept if (e.a, e.b) not in lone]
        frames = place_origins(names, kept)
        members: dict[str, list[str]] = {}
        for name in sorted(frames):
            members.setdefault(frames[name].root, []).append(name)
        gross: tuple[float, str, str] | None = None
        loose: tuple[float, str, str] | None = None
        fits = []
        for root, group in sorted(members.items()):
            inside = [matches[(e.a, e.b)] for e in kept if frames[e.a].root == root]
            if len(inside) < len(group):
                continue
            plain, plain_errors = _refined(frames, group, inside, (None,))
            loose = _worst(loose, inside, plain_errors, tolerance_m)
            if max(plain_errors) > GROSS_FACTOR * tolerance_m:
                gross = _worst(gross, inside, _refined(plain, group, inside, NARROWING_SCALES_M)[1],
                               GROSS_FACTOR * tolerance_m)
            fits.append((plain, group, inside))
        worst = gross or loose
        if worst is None:
            for plain, group, inside in fits:
                frames.update(_refined(plain, group, inside, (ROBUST_SCALE_M,))[0])
            return frames, dropped
        dropped.append(((worst[1], worst[2]), INCONSISTENT))
        kept = [e for e in kept if (e.a, e.b) != (worst[1], worst[2])]


def _worst(worst: tuple[float, str, str] | None, edges: Sequence[EdgeMatches], errors: Sequence[float],
           bound: float) -> tuple[float, str, str] | None:
    """The largest error over `bound` among `edges` and the worst so far, with its pair."""
    for edge, error in zip(edges, errors):
        if error > bound and (worst is None or error > worst[0]):
            worst = (error, edge.a, edge.b)
    return worst
