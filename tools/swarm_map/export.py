"""The map as data: plain JSON in the consensus frame, or GeoJSON when the frame's geographic origin is known.

Pure. GeoJSON positions are [longitude, latitude] from a flat-earth tangent at the given origin
(the inverse of drone_agent.navigation.geodesy.north_east), good over a few kilometres.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from drone_agent.navigation.geodesy import EARTH_RADIUS_M
from tools.swarm_map.layers import MapLayers


def lat_lon(north: float, east: float, origin: tuple[float, float]) -> tuple[float, float]:
    """Degrees (lat, lon) of a point `north`, `east` metres from `origin` (lat, lon in degrees)."""
    lat0, lon0 = origin
    if not (-90.0 < lat0 < 90.0 and -180.0 <= lon0 <= 180.0):
        raise ValueError(f"geographic origin ({lat0}, {lon0}) is not a latitude in (-90, 90) and longitude")
    lat = lat0 + math.degrees(north / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, (lon + 180.0) % 360.0 - 180.0


def _rounded(values: np.ndarray) -> list[float]:
    return [round(float(v), 3) for v in values]


def to_json(layers: MapLayers) -> dict[str, Any]:
    """Fused landmarks and tracks in local consensus-frame metres (NED: x north, y east, z down)."""
    return {
        "swarm": layers.swarm,
        "agent": layers.agent,
        "frame": {"consensus_origin": layers.consensus_origin, "axes": "NED metres"},
        "map_hash": layers.map_hash,
        "landmarks": [
            {"position": _rounded(position), "sigma": round(float(sigma), 3),
             "sources": [[origin, seq] for origin, seq in refs]}
            for position, sigma, refs in zip(layers.positions, layers.sigmas, layers.sources)
        ],
        "tracks": {origin: [_rounded(point) for point in track] for origin, track in sorted(layers.tracks.items())},
        "unplaced_tracks": list(layers.unplaced),
    }


def to_geojson(layers: MapLayers, origin: tuple[float, float]) -> dict[str, Any]:
    """A FeatureCollection: a Point per fused landmark, a LineString (or Point) per track."""
    def coordinates(point: np.ndarray) -> list[float]:
        lat, lon = lat_lon(float(point[0]), float(point[1]), origin)
        return [round(lon, 8), round(lat, 8)]

    features: list[dict[str, Any]] = []
    for index, (position, sigma, refs) in enumerate(zip(layers.positions, layers.sigmas, layers.sources)):
        features.append({
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": coordinates(position)},
            "properties": {"kind": "landmark", "index": index, "sigma_m": round(float(sigma), 3),
                           "sources": [f"{o}/{s}" for o, s in refs], "local_ned_m": _rounded(position)},
        })
    for name, track in sorted(layers.tracks.items()):
        points = [coordinates(point) for point in track]
        geometry = {"type": "LineString", "coordinates": points} if len(points) > 1 else \
            {"type": "Point", "coordinates": points[0]}
        features.append({"type": "Feature", "geometry": geometry,
                         "properties": {"kind": "track", "origin": name, "samples": len(points)}})
    return {
        "type": "FeatureCollection",
        "features": features,
        "properties": {"swarm": layers.swarm, "agent": layers.agent, "consensus_origin": layers.consensus_origin,
                       "map_hash": layers.map_hash, "geographic_origin": list(origin)},
    }
