"""Eq. 1 and eq. 3 on the twin's ground truth: with perfect calibration they give the truth exactly."""

from __future__ import annotations

import numpy as np

from dvstear.chain import TaskCalibration, ecmi_T_ecm, eye_T_s, s_T_psm
from dvstear.geometry import invert, transform_error
from dvstear.sim import DVRKTwin, EcmMove, ErrorModel


def test_eq1_and_eq3_against_truth_with_the_ecm_moving():
    twin = DVRKTwin(
        task="wire-chaser",
        setup="B",
        error_model=ErrorModel.perfect(),
        ecm_moves=(EcmMove(5.0, 2.0, (0.1, -0.05, 0.01, 0.2)),),
    )
    truth = twin.evaluation()
    t_reg = twin.epoch_ns  # registration at the start
    cal = TaskCalibration(
        lci_T_s=truth.lc_T_s(t_reg),
        rci_T_s=truth.rc_T_s(t_reg),
        ecm_T_lc=truth.ecm_T_lc,
        ecm_T_rc=truth.ecm_T_rc,
        cart_T_ecmi=truth.cart_T_ecm(t_reg),
        c_T_ck_left={"PSM1": np.eye(4)},
    )
    for t in (t_reg, t_reg + 6_000_000_000, t_reg + 20_000_000_000):  # before, during, after the ECM move
        cart_T_ecm = twin.reported_arm("ECM", t, 0).measured_cp
        ecm_T_psm = twin.reported_arm("PSM1", t, 0).measured_cp
        d, a = transform_error(cal.s_T_psm("PSM1", cart_T_ecm, ecm_T_psm), truth.s_T_psm("PSM1", t))
        assert d < 1e-9 and a < 1e-9
        d, a = transform_error(cal.lc_T_s(cart_T_ecm), truth.lc_T_s(t))
        assert d < 1e-9 and a < 1e-9
        d, a = transform_error(cal.rc_T_s(cart_T_ecm), truth.rc_T_s(t))
        assert d < 1e-9 and a < 1e-9


def test_inner_letters_cancel(rng):
    from tests.conftest import random_transform

    lci_T_s, ecm_T_lc, cart_T_ecmi, cart_T_ecm, ecm_T_psm = (random_transform(rng) for _ in range(5))
    got = s_T_psm(lci_T_s, np.eye(4), ecm_T_lc, ecmi_T_ecm(cart_T_ecmi, cart_T_ecm), ecm_T_psm)
    # s_T_psm = s_T_lci @ lci_T_ecmi @ ecmi_T_cart @ cart_T_ecm @ ecm_T_psm
    expected = invert(lci_T_s) @ invert(ecm_T_lc) @ invert(cart_T_ecmi) @ cart_T_ecm @ ecm_T_psm
    np.testing.assert_allclose(got, expected, atol=1e-12)
    np.testing.assert_allclose(eye_T_s(ecm_T_lc, np.eye(4), lci_T_s), lci_T_s, atol=1e-12)
