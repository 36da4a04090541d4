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


def test_api_correction_from_touches_uses_the_tools_own_tip(rng):
    """Touches of fiducials -> c_T_ck through chain.p_ck_reported with the instrument's jaw tip, exactly."""
    from dvstear.calibration.api_correction import api_correction_from_touches
    from dvstear.chain import p_c_actual, p_ck_reported
    from dvstear.geometry.transforms import invert
    from dvstear.kinematics.tools import jaw_tip_psm
    from tests.conftest import random_transform

    tip = jaw_tip_psm("LARGE_NEEDLE_DRIVER:420006[1]")
    np.testing.assert_allclose(tip, [0.0, 0.0, 0.0102])  # dvrk_model's tool_tip for family 006
    ecm_T_c = random_transform(rng, 0.02)
    c_T_s = random_transform(rng, 0.1)
    c_T_ck_true = random_transform(rng, 0.004)  # the kinematics' error, in the camera frame
    p_s = rng.uniform(-0.04, 0.04, (16, 3))
    # the PSM poses that put the (truly) touching tip on each fiducial, as the kinematics report them
    ecm_T_psm = []
    for p in p_s:
        true_tip_c = p_c_actual(c_T_s, p[None])[0]
        reported_tip_c = invert(c_T_ck_true) @ np.append(true_tip_c, 1.0)
        c_T_psm = random_transform(rng, 0.0)
        c_T_psm[:3, 3] = reported_tip_c[:3] - c_T_psm[:3, :3] @ tip
        ecm_T_psm.append(ecm_T_c @ c_T_psm)
    ecm_T_psm = np.stack(ecm_T_psm)
    np.testing.assert_allclose(
        p_ck_reported(ecm_T_c, ecm_T_psm, tip),
        (invert(c_T_ck_true)[None, :3, :3] @ p_c_actual(c_T_s, p_s)[..., None])[..., 0] + invert(c_T_ck_true)[:3, 3],
        atol=1e-12,
    )
    r = api_correction_from_touches(ecm_T_c, c_T_s, ecm_T_psm, p_s, tip, fit=range(8), test=range(8, 16))
    np.testing.assert_allclose(r.c_T_ck, c_T_ck_true, atol=1e-9)
    assert r.heldout_mean_mm < 1e-6 and r.uncorrected_heldout_mm.mean() > 0.1
