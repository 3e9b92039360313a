"""The mapping layer's own landmark record: who saw it, where (origin's local NED frame), what it looks like."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

HISTOGRAM_BINS = 512
MAX_ABS_POSITION_M = 1.0e7  # beyond any flight; keeps every fit and residual finite
_ORIGIN_ID = re.compile(r"^[a-z0-9_-]{1,64}$")


@dataclass(frozen=True, eq=False)
class MapLandmark:
    """One immutable landmark: (origin, seq) identifies it; position is NED metres in the origin's frame."""

    origin: str
    seq: int
    position: np.ndarray
    histogram: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.origin, str) or not _ORIGIN_ID.match(self.origin):
            raise ValueError(f"origin must match [a-z0-9_-]{{1,64}}, got {self.origin!r}")
        if isinstance(self.seq, bool) or not isinstance(self.seq, (int, np.integer)) or self.seq < 0:
            raise ValueError(f"seq must be a non-negative int, got {self.seq!r}")
        position = np.array(self.position, dtype=np.float64).reshape(-1)
        coordinates = position.tolist()  # three Python floats: checked in a third of numpy's time
        if len(coordinates) != 3 or not all(map(math.isfinite, coordinates)):
            raise ValueError(f"position must be 3 finite numbers, got {self.position!r}")
        if max(map(abs, coordinates)) > MAX_ABS_POSITION_M:
            raise ValueError(f"position must lie within {MAX_ABS_POSITION_M:g} m of the origin, got {position}")
        histogram = np.asarray(self.histogram)
        if histogram.shape != (HISTOGRAM_BINS,) or histogram.dtype != np.uint8:
            raise ValueError(f"histogram must be uint8 of shape ({HISTOGRAM_BINS},), got "
                             f"{histogram.dtype} {histogram.shape}")
        position.setflags(write=False)
        histogram = histogram.copy()
        histogram.setflags(write=False)
        object.__setattr__(self, "seq", int(self.seq))
        object.__setattr__(self, "position", position)
        object.__setattr__(self, "histogram", histogram)

    @property
    def key(self) -> tuple[str, int]:
        """The landmark's identity across the swarm."""
        return (self.origin, self.seq)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MapLandmark):
            return NotImplemented
        return (self.key == other.key and np.array_equal(self.position, other.position)
                and np.array_equal(self.histogram, other.histogram))

    def __hash__(self) -> int:
        return hash(self.key)
