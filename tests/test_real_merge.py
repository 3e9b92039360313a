"""Real data: two flights cut from the phantom3-village survey, merged and checked against the trajectory.

Measured (tools/eval_real_merge.py prints it): the estimation stage meets the target on the true pairs
(yaw 0.34 deg, 2.3 m), but histogram matching does not deliver them: 1646 pairs pass 0.6, 23 true.
With the paper's 3x3 bins the library defaults refuse the merge (no wild transform), and a loose
setting keeps a fit that chance explains thousands of times over. With the agent's own settings (7x7
bins, the matching of runtime.map_service.mapping_params) the merge meets issue 4's target (1.2 deg, 8.5 m).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from drone_agent.mapping.params import MappingParams
from drone_agent.perception.frames import Grid
from drone_agent.runtime.config import MappingSection, PerceptionSection
from drone_agent.runtime.map_service import mapping_params

eval_real_merge = pytest.importorskip("tools.eval_real_merge")

YAW_TARGET_DEG = 3.0
TRANSLATION_TARGET_M = 10.0


Flights = tuple[Any, Any]


@pytest.fixture(scope="module")
def flights(village_dir: Path) -> Flights:
    pair: Flights = eval_real_merge.split_flights(village_dir)
    return pair


def test_split_is_two_disjoint_flights_with_landmarks_and_shared_places(flights: Flights) -> None:
    one, two = flights
    assert one.origin != two.origin and len(one.landmarks) > 20 and len(two.landmarks) > 20
    report = eval_real_merge.evaluate(one, two, MappingParams())
    print("\n" + "\n".join(report.lines()))
    assert report.shared_places >= 10


def test_estimation_meets_the_target_on_the_true_pairs(flights: Flights) -> None:
    report = eval_real_merge.evaluate(*flights, MappingParams())
    assert report.oracle_yaw_error_deg <= YAW_TARGET_DEG
    assert report.oracle_translation_error_m <= TRANSLATION_TARGET_M


def test_default_merge_accepts_no_wild_transform(flights: Flights) -> None:
    report = eval_real_merge.evaluate(*flights, MappingParams())
    if report.accepted:
        assert report.yaw_error_deg <= YAW_TARGET_DEG and report.translation_error_m <= TRANSLATION_TARGET_M


def test_loose_matching_on_the_papers_bins_keeps_a_fit_chance_explains(flights: Flights) -> None:
    """Even loose matching (top 3, 10 m, no significance test) leaves the paper's 3x3 bins to chance: the
    few true candidates (4-6 of 97) hold up a 4-5 inlier fit, and chance alone gives thousands as well
    supported, so RANSAC's draws pick the winner. At bin centres 256 iterations kept a right one (1.4 deg)
    and 4096 one 85 deg off. The defaults' significance test refuses such fits (see the test above)."""
    loose = MappingParams(top_k=3, inlier_threshold_m=10.0, fusion_radius_m=10.0, max_false_alarms=math.inf)
    report = eval_real_merge.evaluate(*flights, loose)
    print("\n" + "\n".join(report.lines()))
    assert report.true_candidates >= loose.min_inliers
    assert report.accepted and report.false_alarms > 100


def test_the_agents_own_settings_meet_the_target(village_dir: Path) -> None:
    section = PerceptionSection()
    grid = Grid(section.grid, section.grid, section.sub_grid, section.sub_grid)
    report = eval_real_merge.evaluate(*eval_real_merge.split_flights(village_dir, grid), mapping_params(MappingSection()))
    print("\n" + "\n".join(report.lines()))
    assert report.accepted
    assert report.yaw_error_deg <= YAW_TARGET_DEG
    assert report.translation_error_m <= TRANSLATION_TARGET_M
