"""Real data: two flights cut from the phantom3-village survey, merged and checked against the trajectory.

Measured (tools/eval_real_merge.py prints it): the estimation stage meets the target on the true pairs
(yaw 0.13 deg, 2.9 m), but histogram matching does not deliver them: 1646 pairs pass 0.6, 12 true.
So the default merge refuses (no wild transform), and the loose setting (mutual top-3, 10 m, no
significance test) finds yaw within 3 deg but translation ~16 m: the 10 m target is NOT met.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from drone_agent.mapping.params import MappingParams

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


def test_loose_matching_recovers_yaw_within_3_degrees(flights: Flights) -> None:
    """Translation stays above the 10 m target here (printed), so only the yaw is asserted."""
    loose = MappingParams(top_k=3, inlier_threshold_m=10.0, fusion_radius_m=10.0, max_false_alarms=math.inf)
    report = eval_real_merge.evaluate(*flights, loose)
    print("\n" + "\n".join(report.lines()))
    assert report.accepted and report.true_inliers == report.inliers
    assert report.yaw_error_deg <= YAW_TARGET_DEG
