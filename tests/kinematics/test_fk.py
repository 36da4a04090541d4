"""Forward kinematics against the dVRK's documented check values and the console's composition."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dvstear.errors import KinematicsError
from dvstear.geometry import invert, rotation_angle_between
from dvstear.kinematics import PatientCart, load_ecm, load_psm, load_suj
from dvstear.kinematics.arms import endoscope_tip_offset
from tests.conftest import shared_data

# The files write pi/2 as 1.5708 (3.7e-6 rad short), so check values hold to ~1e-5 m / rad.
FILE_TOL_M = 1e-5
FILE_TOL = 2e-5
R_HOME = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@pytest.mark.parametrize("arm", ["psm-classic", "psm-si"])
def test_psm_check_values_packaged(arm):
    psm = load_psm(arm)
    home = psm.fk(np.zeros(6))
    np.testing.assert_allclose(home[:3, 3], [0.0, 0.0, 0.0065], atol=FILE_TOL_M)
    np.testing.assert_allclose(home[:3, :3], R_HOME, atol=FILE_TOL)
    q = np.zeros(6)
    q[2] = 0.10
    inserted = psm.fk(q)
    np.testing.assert_allclose(inserted[:3, 3], [0.0, 0.0, -0.0935], atol=FILE_TOL_M)
    np.testing.assert_allclose(inserted[:3, :3], R_HOME, atol=FILE_TOL)


@pytest.mark.parametrize(
    "name",
    ["PSM_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_400006.json", "PSM_Si_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_420006.json"],
)
def test_psm_check_values_real_files(name):
    psm = load_psm(shared_data("dvrk-config", "arm", name))
    q = np.zeros(6)
    np.testing.assert_allclose(psm.fk(q)[:3, 3], [0.0, 0.0, 0.0065], atol=FILE_TOL_M)
    q[2] = 0.10
    np.testing.assert_allclose(psm.fk(q)[:3, 3], [0.0, 0.0, -0.0935], atol=FILE_TOL_M)
    np.testing.assert_allclose(psm.fk(q)[:3, :3], R_HOME, atol=FILE_TOL)


def test_batched_fk_matches_single(rng):
    psm = load_psm("psm-si")
    qs = rng.uniform(psm.chain.lower, psm.chain.upper, size=(50, 6))
    batch = psm.fk(qs)
    for q, pose in zip(qs, batch, strict=True):
        np.testing.assert_allclose(pose, psm.fk(q), atol=1e-12)


def test_insertion_moves_along_the_shaft(rng):
    psm = load_psm("psm-si")
    for _ in range(100):
        q = rng.uniform(psm.chain.lower, psm.chain.upper)
        q[2] = 0.1
        a = psm.fk(q)
        q[2] = 0.15
        b = psm.fk(q)
        # the RCM, the pitch axis and the shaft stay on one line through the origin
        shaft = psm.chain.frames(q)[2][:3, 2]
        step = b[:3, 3] - a[:3, 3]
        np.testing.assert_allclose(step, 0.05 * shaft, atol=1e-12)
        assert rotation_angle_between(a, b) < 1e-12


def test_joint_validation():
    psm = load_psm("psm-si")
    with pytest.raises(KinematicsError, match="expected 6 joint values"):
        psm.fk(np.zeros(5))
    with pytest.raises(KinematicsError, match="NaN"):
        psm.fk([0, 0, np.nan, 0, 0, 0])
    assert psm.chain.limit_violations([0, 0, 0.3, 0, 0, 0]) == ["insertion = 0.3 m outside [0, 0.29]"]


def test_endoscope_tip_offsets():
    straight = endoscope_tip_offset("Si_HD_STRAIGHT")
    np.testing.assert_array_equal(straight[:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    up = endoscope_tip_offset("Si_HD_UP")
    down = endoscope_tip_offset("Classic_SD_DOWN")
    np.testing.assert_allclose(invert(straight) @ up, _rot_x(-np.pi / 6), atol=1e-12)
    np.testing.assert_allclose(invert(straight) @ down, _rot_x(np.pi / 6), atol=1e-12)
    assert endoscope_tip_offset("Custom_STRAIGHT")[2, 3] == pytest.approx(0.18)
    ecm = load_ecm("ecm-si-up")
    q = np.array([0.1, -0.2, 0.1, 0.3])
    np.testing.assert_allclose(ecm.fk(q), ecm.chain.fk(q) @ up, atol=1e-12)


def _rot_x(angle):
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec([angle, 0, 0]).as_matrix()
    return out


def test_ecm_looks_down_the_scope():
    ecm = load_ecm("ecm-classic")
    q = np.array([0.0, 0.0, 0.1, 0.0])
    tip = ecm.fk(q)
    # insertion 0.1 puts the tip at -(0.1 - 0.3822 + 0.3829) = -0.1007 along the RCM z axis
    np.testing.assert_allclose(tip[:3, 3], [0.0, 0.0, -0.1007], atol=FILE_TOL_M)
    # the camera looks along +z of the ECM tip frame, which is the insertion direction
    np.testing.assert_allclose(tip[:3, 2], [0.0, 0.0, -1.0], atol=FILE_TOL)


def test_si_setup_joints_compose_like_the_console(rng):
    cart = PatientCart.si_default()
    suj = cart.suj
    assert suj.generation == "Si"
    assert suj["PSM3"].n_active == 5 and suj["PSM1"].n_active == 4
    assert suj["PSM1"].joint_names == ["SUJ_PSM1_J0", "SUJ_PSM1_J1", "SUJ_PSM1_J2", "SUJ_PSM1_J3"]
    q_ecm = np.array([0.05, -0.1, 0.12, 0.2])
    q_psm = np.array([0.1, 0.2, 0.12, 0.3, -0.2, 0.1])
    cart_T_ecm = cart.cart_T_ecm(q_ecm)
    # by hand: world_to_SUJ @ DH(q, passive zero) @ SUJ_tip_to_tool_origin @ ECM DH @ tip offset
    arm = suj["ECM"]
    full = np.r_[arm.simulated_position, 0.0, 0.0]
    expected = arm.world_to_suj @ arm.chain.fk(full) @ arm.suj_tip_to_base @ cart.ecm.fk(q_ecm)
    np.testing.assert_allclose(cart_T_ecm, expected, atol=1e-12)
    for name in ("PSM1", "PSM3"):
        ecm_T_psm = cart.ecm_T_psm(name, q_psm, q_ecm)
        by_hand = invert(cart_T_ecm) @ suj[name].fk() @ cart.psm(name).fk(q_psm)
        np.testing.assert_allclose(ecm_T_psm, by_hand, atol=1e-12)
    # moving the ECM changes ecm_T_psm but not cart_T_psm
    moved = q_ecm + [0.1, 0.05, 0.01, -0.2]
    cart_T_psm_a = cart.cart_T_ecm(q_ecm) @ cart.ecm_T_psm("PSM1", q_psm, q_ecm)
    cart_T_psm_b = cart.cart_T_ecm(moved) @ cart.ecm_T_psm("PSM1", q_psm, moved)
    np.testing.assert_allclose(cart_T_psm_a, cart_T_psm_b, atol=1e-12)


def test_si_passive_joint_keeps_mounting_angle():
    # the ECM SUJ's passive joint carries theta = -70 degrees: the ECM's mounting pitch
    suj = load_suj("suj-si")
    ecm_links = suj["ECM"].chain.links
    assert ecm_links[4].mode == "passive" and ecm_links[4].theta == pytest.approx(np.deg2rad(-70), abs=1e-4)
    assert load_ecm("ecm-si").mounting_pitch == pytest.approx(np.deg2rad(-70), abs=1e-5)


def test_classic_and_fixed_suj():
    classic = PatientCart.classic_default()
    assert classic.suj.generation == "Classic" and classic.suj["PSM1"].n_active == 6
    assert np.isfinite(classic.ecm_T_psm("PSM1", np.r_[0, 0, 0.1, 0, 0, 0], np.r_[0, 0, 0.1, 0])).all()
    fixed = load_suj("suj-fixed")
    np.testing.assert_array_equal(fixed["PSM3"].fk()[:3, 3], [0.0, 0.0, 3.0])
    with pytest.raises(KinematicsError, match='no setup joints for arm "PSM9"'):
        fixed["PSM9"]
    with pytest.raises(KinematicsError, match="expected 4 active joint values"):
        load_suj("suj-si")["PSM1"].fk(np.zeros(6))
