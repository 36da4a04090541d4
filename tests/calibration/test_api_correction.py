"""API correction: Kabsch-Umeyama recovers rigid motions; RANSAC ignores a mistouched fiducial."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.calibration.api_correction import api_correction, kabsch_umeyama
from dvstear.calibration.intrinsics import CalibrationError
from dvstear.geometry import transform_error
from tests.conftest import random_transform


def test_kabsch_exact(rng):
    for _ in range(100):
        T = random_transform(rng, 0.05)
        p = rng.uniform(-0.05, 0.05, (8, 3))
        q = p @ T[:3, :3].T + T[:3, 3]
        dist, ang = transform_error(kabsch_umeyama(p, q), T)
        assert dist < 1e-12 and ang < 1e-12


def test_never_a_reflection(rng):
    p = rng.uniform(-0.05, 0.05, (6, 3))
    q = p * np.array([1.0, 1.0, -1.0])  # a mirror image: the best rotation, not the mirror
    T = kabsch_umeyama(p, q)
    assert np.linalg.det(T[:3, :3]) > 0


def test_fit_and_held_out_with_a_bad_touch(rng):
    T_true = random_transform(rng, 0.03)  # a 10-50 mm class of error
    p_rep = rng.uniform(-0.04, 0.04, (16, 3)) + [0, 0, 0.12]
    p_act = p_rep @ T_true[:3, :3].T + T_true[:3, 3] + rng.normal(0, 0.1e-3, (16, 3))
    p_act[2] += [0.006, 0.0, 0.0]  # the tool slipped off fiducial 2
    res = api_correction(p_rep, p_act, fit=range(8), test=range(8, 16))
    assert 2 not in res.inliers and len(res.inliers) == 7
    assert res.heldout_mean_mm < 0.3
    assert res.uncorrected_heldout_mm.mean() > 5.0


def test_errors():
    with pytest.raises(CalibrationError, match="at least 3"):
        api_correction(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(CalibrationError, match="collinear"):
        kabsch_umeyama(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]))
    with pytest.raises(CalibrationError, match="NaN"):
        api_correction(np.full((4, 3), np.nan), np.zeros((4, 3)))
