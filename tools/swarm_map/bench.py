"""Benchmark: the zenoh decoder per message kind against protocol.codec.decode alone, and the map picture
for many landmarks against encoding that picture as PNG, both baselines measured in the same run.

Run: .venv/bin/python -m tools.swarm_map.bench
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable

import cv2
import numpy as np

from protocol import codec, models
from tools.swarm_map.layers import build_layers
from tools.swarm_map.render import render_map
from tools.swarm_map.zenoh_decoder import decode

KEY = bytes(range(32))
SWARM = "bench"


def per_call_us(action: Callable[[], object], repeat: int) -> float:
    """Median-of-five microseconds per call of `action`, `repeat` calls a round."""
    rounds = []
    for _ in range(5):
        started = time.perf_counter()
        for _ in range(repeat):
            action()
        rounds.append((time.perf_counter() - started) / repeat * 1e6)
    return sorted(rounds)[2]


def sample_messages(landmarks: int) -> dict[str, models.Message]:
    """A descriptor, a status and a map of `landmarks` fused landmarks, as agents send them."""
    rng = np.random.default_rng(1)
    histogram = rng.integers(0, 256, 512, dtype=np.uint8).tobytes()
    descriptor = models.LandmarkDescriptor(origin="d001", seq=42, captured_at=1.7e9, position=(10.0, -4.0, 0.0),
                                           sigma=1.5, scheme="hsv888", histogram=histogram, density=0.4,
                                           has_image=True)
    status = models.Status(agent="d001", uptime_s=60.0, own_landmarks=40, peer_landmarks=400, fused_landmarks=380,
                           mapped_landmarks=440,
                           peers_seen=tuple(f"d{i:03d}" for i in range(50)), alignment=models.Alignment.ALIGNED,
                           consensus_origin="d000", aligned_origins=tuple(f"d{i:03d}" for i in range(50)),
                           traffic={}, rejected={}, sources={}, map_hash="ab" * 8, position=(1.0, 2.0, -60.0))
    fused = tuple(models.FusedLandmark(position=(float(x), float(y), 0.0), sigma=1.0,
                                       sources=(models.LandmarkRef(origin=f"d{i % 50:03d}", seq=i),))
                  for i, (x, y) in enumerate(rng.uniform(-500, 500, (landmarks, 2))))
    frames = {f"d{i:03d}": models.FramePose(x=10.0 * i, y=0.0, z=0.0, yaw=math.remainder(0.1 * i, math.tau))
              for i in range(50)}
    snapshot = models.GlobalMap(agent="d001", consensus_origin="d000", map_hash="ab" * 8, frames=frames,
                                landmarks=fused)
    return {"descriptor": descriptor, "status": status, "global_map": snapshot}


def main() -> None:
    """Print the figures and their ratios to the baselines."""
    messages = sample_messages(2000)
    print("zenoh decoder (no key: unverified), us per message; baseline protocol.codec.decode with the key")
    for name, message in messages.items():
        payload = codec.encode(message, KEY, swarm=SWARM)
        repeat = 20 if name == "global_map" else 2000
        baseline = per_call_us(lambda: codec.decode(payload, KEY, swarm=SWARM), repeat)
        ours = per_call_us(lambda: decode("swarm/bench/x/d001", payload), repeat)
        print(f"  {name:<11} {len(payload):>7} B  decoder {ours:9.1f} us  codec {baseline:9.1f} us  "
              f"ratio {ours / baseline:5.2f}")
    snapshot = messages["global_map"]
    assert isinstance(snapshot, models.GlobalMap)
    tracks = {f"d{i:03d}": [(float(t), float(t) * 0.5, -60.0) for t in range(0, 300, 10)] for i in range(50)}
    layers = build_layers(SWARM, snapshot, tracks)
    thumbnail = np.random.default_rng(2).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    thumbnails = {refs[0]: thumbnail for refs in layers.sources[:300]}
    picture = render_map(layers, thumbnails)
    render_ms = per_call_us(lambda: render_map(layers, thumbnails), 3) / 1000
    png_ms = per_call_us(lambda: cv2.imencode(".png", picture), 3) / 1000
    print(f"render 1200x900, {len(layers.positions)} landmarks, 300 thumbnails, 50 tracks: {render_ms:.1f} ms; "
          f"PNG encode of it {png_ms:.1f} ms; ratio {render_ms / png_ms:.2f}")


if __name__ == "__main__":
    main()
