"""Shared fixtures: seeded randomness and the real reference data beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

#: ../shared/data relative to the repository root (override with DVSTEAR_SHARED_DATA).
SHARED_DATA = Path(
    os.environ.get("DVSTEAR_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data")
)


def shared_data(*parts: str) -> Path:
    """Path under ../shared/data, or skip the test saying clearly that the data set is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"reference data absent: {path} not found (expected ../shared/data beside the checkout)")
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def random_transform(rng: np.random.Generator, scale_m: float = 0.5) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    out = np.eye(4)
    out[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    out[:3, 3] = rng.uniform(-scale_m, scale_m, 3)
    return out
