"""MapLandmark refuses malformed records and is immutable once built."""
from __future__ import annotations

import numpy as np
import pytest

from drone_agent.mapping.landmark import MapLandmark, landmark_batch

HIST = np.arange(512, dtype=np.int64).astype(np.uint8)


MALFORMED = [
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
]


@pytest.mark.parametrize("origin, seq, position, histogram", MALFORMED)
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


def test_a_batch_builds_what_the_constructor_builds_from_read_only_copies() -> None:
    positions = np.array([[1.0, 2.0, 0.0], [-3.0, 4.5, 1.0], [0.0, 0.0, -2.0]])
    histograms = np.stack([HIST, HIST[::-1], np.zeros(512, dtype=np.uint8)])
    batch = landmark_batch(["a", "b-2", "a"], [0, 7, 3], positions, histograms)
    one_by_one = [MapLandmark(o, s, p, h) for o, s, p, h in zip(["a", "b-2", "a"], [0, 7, 3], positions, histograms)]
    assert batch == one_by_one and [lm.key for lm in batch] == [("a", 0), ("b-2", 7), ("a", 3)]
    positions[0, 0], histograms[1, 0] = 99.0, 1
    assert batch[0].position[0] == 1.0 and batch[1].histogram[0] == HIST[-1]
    for landmark in batch:
        with pytest.raises(ValueError):
            landmark.position[0] = 5.0
        with pytest.raises(ValueError):
            landmark.histogram[0] = 5


@pytest.mark.parametrize("origin, seq, position, histogram", MALFORMED)
def test_a_batch_with_one_malformed_landmark_is_refused(origin: str, seq: int, position: tuple[float, ...],
                                                        histogram: np.ndarray) -> None:
    good = ("drone-1", 1, (0.0, 0.0, 0.0), HIST)
    rows = [good, (origin, seq, position, histogram), good]
    with pytest.raises(ValueError):
        landmark_batch([r[0] for r in rows], [r[1] for r in rows],
                       np.array([np.array(r[2], dtype=np.float64) for r in rows], dtype=object),
                       np.array([r[3] for r in rows], dtype=object))


def test_a_batch_takes_numpy_seqs_as_the_constructor_does() -> None:
    batch = landmark_batch(["a"], [np.int64(5)], np.zeros((1, 3)), HIST[None])
    assert batch == [MapLandmark("a", 5, np.zeros(3), HIST)] and type(batch[0].seq) is int
