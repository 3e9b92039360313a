"""Every tunable of the mapping layer in one validated, hashable record."""
from __future__ import annotations

import math
from dataclasses import dataclass

from drone_agent.mapping.alignment import Model


@dataclass(frozen=True)
class MappingParams:
    """Matching, robust estimation and fusion settings (defaults: paper's 0.6 threshold, 4-DoF model).

    The 8 m inlier threshold is what two drones' landmarks of one place are apart on the simulator
    (bins sample the ground at different points), not the sub-metre position noise; mutual=False
    (each landmark's best match either way) is what the agent uses (tools/eval_sim_merge.py).

    max_false_alarms bounds how many transforms as well supported as the one found chance alone would
    yield (a contrario test); math.inf turns the test off and leaves min_inliers alone to decide.
    max_yaw_sigma_deg refuses pairs whose matches pin the heading down too loosely (a shared corner);
    math.inf (the default) leaves it to the other tests. Up to weak_yaw_sigma_deg (if set) such a pair
    is accepted as weak instead: it stays in the map only where accepted pairs close a loop through it,
    or where it is the only pair of one of its origins (frame_graph.bridges).
    max_landmarks_per_origin caps what one (possibly hostile) origin can cost: its lowest seqs are used.
    """

    model: Model = Model.YAW4
    min_correlation: float = 0.6
    top_k: int = 1
    mutual: bool = True
    inlier_threshold_m: float = 8.0
    min_inliers: int = 4
    iterations: int = 256
    refinements: int = 3
    min_spread_m: float = 1.0
    fusion_radius_m: float = 3.0
    max_false_alarms: float = 1.0
    max_yaw_sigma_deg: float = math.inf
    weak_yaw_sigma_deg: float | None = None
    max_landmarks_per_origin: int = 5000

    def __post_init__(self) -> None:
        object.__setattr__(self, "model", Model(self.model))
        if not -1.0 <= self.min_correlation <= 1.0:
            raise ValueError(f"min_correlation must lie in [-1, 1], got {self.min_correlation}")
        for name in ("top_k", "iterations", "refinements", "max_landmarks_per_origin"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.min_inliers < self.model.minimal_sample:
            raise ValueError(f"min_inliers must be >= {self.model.minimal_sample} for {self.model.value}")
        for name in ("inlier_threshold_m", "fusion_radius_m", "min_spread_m"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive finite number, got {value}")
        if not self.max_yaw_sigma_deg > 0:
            raise ValueError(f"max_yaw_sigma_deg must be > 0 (math.inf disables), got {self.max_yaw_sigma_deg}")
        if self.weak_yaw_sigma_deg is not None and not self.weak_yaw_sigma_deg >= self.max_yaw_sigma_deg:
            raise ValueError(f"weak_yaw_sigma_deg must be >= max_yaw_sigma_deg ({self.max_yaw_sigma_deg}), "
                             f"got {self.weak_yaw_sigma_deg}")
        if not self.max_false_alarms > 0:
            raise ValueError(f"max_false_alarms must be > 0 (math.inf disables), got {self.max_false_alarms}")
