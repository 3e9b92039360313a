"""What a map picture or export holds, in the consensus frame: fused landmarks and each origin's track.

Pure: a GlobalMap snapshot plus Status.position samples in, numpy arrays out. An agent's position is
in its own local frame (its origin is its id); the snapshot's frame pose moves it into the consensus
frame. Tracks of origins outside the snapshot's component cannot be placed and are listed apart.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from drone_agent.mapping.transform import yaw_rotation
from protocol.models import FramePose, GlobalMap


@dataclass(frozen=True)
class MapLayers:
    """Landmarks (n, 3) with sigmas and sources, and tracks (k, 3) per origin, all in the consensus frame."""

    swarm: str
    agent: str
    consensus_origin: str
    map_hash: str
    positions: np.ndarray
    sigmas: np.ndarray
    sources: tuple[tuple[tuple[str, int], ...], ...]
    tracks: Mapping[str, np.ndarray]
    unplaced: tuple[str, ...]

    @property
    def origins(self) -> list[str]:
        """Every origin with a track or a landmark source, sorted."""
        named = {origin for refs in self.sources for origin, _ in refs}
        return sorted(named | set(self.tracks))


def to_consensus(pose: FramePose, points: np.ndarray) -> np.ndarray:
    """Points (k, 3) of an origin's local frame, expressed in the consensus frame through `pose`."""
    rotation = np.array(pose.rotation, dtype=np.float64).reshape(3, 3) if pose.rotation else yaw_rotation(pose.yaw)
    return np.asarray(points, dtype=np.float64) @ rotation.T + np.array([pose.x, pose.y, pose.z])


def build_layers(swarm: str, snapshot: GlobalMap, tracks: Mapping[str, Sequence[Sequence[float]]]) -> MapLayers:
    """The layers of `snapshot`, with every placeable track moved into its consensus frame."""
    landmarks = snapshot.landmarks
    positions = np.array([lm.position for lm in landmarks], dtype=np.float64).reshape(-1, 3)
    sigmas = np.array([lm.sigma for lm in landmarks], dtype=np.float64)
    sources = tuple(tuple((ref.origin, ref.seq) for ref in lm.sources) for lm in landmarks)
    placed: dict[str, np.ndarray] = {}
    unplaced = []
    for origin, points in sorted(tracks.items()):
        pose = snapshot.frames.get(origin)
        if pose is None:
            unplaced.append(origin)
        elif len(points):
            placed[origin] = to_consensus(pose, np.array(points, dtype=np.float64).reshape(-1, 3))
    return MapLayers(swarm, snapshot.agent, snapshot.consensus_origin, snapshot.map_hash, positions, sigmas,
                     sources, placed, tuple(unplaced))
