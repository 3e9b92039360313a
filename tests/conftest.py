"""Shared fixtures: the real data set under ../shared/data, skipped with a reason when absent."""
from __future__ import annotations

from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = PROJECT_ROOT.parent / "shared" / "data"


def _require(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not present: {path} (see ../shared/data/README.md)")
    return path


@pytest.fixture(scope="session")
def village_dir() -> Path:
    """The real Phantom 3 nadir survey: frames/ and trajectory.txt."""
    return _require(SHARED_DATA / "phantom3-village")


@pytest.fixture(scope="session")
def mavlink_dir() -> Path:
    """Real and SITL MAVLink logs (.tlog) and three real nadir frames."""
    return _require(SHARED_DATA / "mavlink")
