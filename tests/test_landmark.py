"""MapLandmark refuses malformed records and is immutable once built."""
from __future__ import annotations

import numpy as np
import pytest

from drone_agent.mapping.landmark import MapLandmark

HIST = np.arange(512, dtype=np.int64).astype(np.uint8)


@pytest.mark.parametrize("origin, seq, position, histogram", [
    ("Bad Id", 0, (0, 0, 0), HIST),
    ("", 0, (0, 0, 0), HIST),
    ("a", -1, (0, 0, 0), HIST),
    ("a", True, (0, 0, 0), HIST),
    ("a", 1.5, (0, 0, 0), HIST),
    ("a", 0, (0, 0), HIST),
    ("a", 0, (0, np.nan, 0), HIST),
    ("a", 0, (0, np.inf, 0), HIST),
    ("a", 0, (1e300, 0, 0), HIST),
    ("a", 0, (0, 0, 0), HIST[:511]),
    ("a", 0, (0, 0, 0), HIST.astype(np.float32)),
])
def test_malformed_landmarks_are_refused(origin: str, seq: int, position: tuple[float, ...],
                                         histogram: np.ndarray) -> None:
    with pytest.raises(ValueError):
        MapLandmark(origin, seq, np.array(position, dtype=np.float64), histogram)


def test_landmark_owns_read_only_copies_and_compares_by_content() -> None:
    source = HIST.copy()
    landmark = MapLandmark("drone-1", 4, np.array([1.0, 2.0, 0.0]), source)
    source[0] = 99
    assert landmark.histogram[0] == 0
    with pytest.raises(ValueError):
        landmark.position[0] = 5.0
    same = MapLandmark("drone-1", 4, np.array([1.0, 2.0, 0.0]), HIST)
    moved = MapLandmark("drone-1", 4, np.array([1.0, 2.5, 0.0]), HIST)
    assert landmark == same and hash(landmark) == hash(same) and landmark != moved
    assert landmark.key == ("drone-1", 4)
