"""Pairwise map alignment and the deterministic global map: pure code, no I/O.

Typical use: feed every MapLandmark held to a GlobalMapBuilder, call build(), compare `digest`s.
"""
from drone_agent.mapping.alignment import Model
from drone_agent.mapping.global_map import GlobalMap, GlobalMapBuilder, PairStats, build_global_map
from drone_agent.mapping.landmark import MapLandmark
from drone_agent.mapping.matching import HeldDescriptors
from drone_agent.mapping.params import MappingParams
from drone_agent.mapping.transform import RigidTransform

__all__ = ["GlobalMap", "GlobalMapBuilder", "HeldDescriptors", "MapLandmark", "MappingParams", "Model",
           "PairStats", "RigidTransform", "build_global_map"]
