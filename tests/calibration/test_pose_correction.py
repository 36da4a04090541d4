"""The pose-dependent kinematic correction's fit, against ground truth of its own model family.

A unit test of the fitter, not a measure of the method: touches are synthesised with a drawn
:class:`~dvstear.kinematics.correction.JointCorrection` as the truth (joint offsets and scales,
shaft sag, the control point's offset, backlash of the outer and wrist joints, the pivot's wobble)
plus a rigid error of the setup joints. Noise-free touches at the protocol's rolls must give a
correction that holds on poses it was not fitted on; the rigid one cannot. (What the method gains
on a robot it was not built from is measured on the twin, whose physics share nothing with it:
``tests/eval/test_extrapolation.py``, ``dvstear eval montecarlo``.)
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dvstear.calibration.api_correction import api_correction
from dvstear.calibration.kinematic_correction import Touches, fit_pose_correction
from dvstear.chain import p_ck_reported
from dvstear.kinematics.correction import GRAVITY_CART, JointCorrection, touch_rolls
from dvstear.kinematics.tools import jaw_tip_psm, psm_for_tool
from tests.conftest import random_transform

TOOL = "LARGE_NEEDLE_DRIVER:420006[1]"


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


#: the truth's parameters' magnitudes: offsets (0.25 deg, 0.25 deg, 2.5 mm), scales (3, 3, 2 %), a sag
#: of 0.1/m, the control point 0.5 mm off, backlash half-widths 0.3 and 1.5 deg, a 2 mm/rad wobble
TRUTH_STD = np.r_[np.deg2rad([0.25, 0.25]), 0.0025, 0.03, 0.03, 0.02, 0.1, [0.0005] * 3]


def _robot(rng: np.random.Generator) -> JointCorrection:
    """A drawn truth: each parameter 0.6 to 1.4 times its magnitude, of random sign (the sag down,
    the dead bands positive)."""

    def draw(std: np.ndarray) -> np.ndarray:
        return rng.choice([-1.0, 1.0], std.shape) * rng.uniform(0.6, 1.4, std.shape) * std

    v = draw(TRUTH_STD)
    v[6] = abs(v[6])
    backlash = np.abs(draw(np.deg2rad([0.3, 0.3, 1.5, 1.5])))
    wobble = draw(np.full(6, 0.002))
    return JointCorrection.from_vector(psm_for_tool(TOOL), np.r_[v, backlash, wobble])


def _session(rng: np.random.Generator, n_poses: int, rolls: np.ndarray):
    """A smooth true joint path through ``n_poses`` held poses (touch-like), and where each is held."""
    goals = np.column_stack(
        [
            rng.uniform(-0.4, 0.3, n_poses),
            rng.uniform(-0.5, 0.1, n_poses),
            rng.uniform(0.12, 0.2, n_poses),
            -1.6 + rolls,
            rng.uniform(-0.4, 0.4, n_poses),
            rng.uniform(-0.4, 0.4, n_poses),
        ]
    )
    path, held = [goals[0]], []
    for k in range(1, n_poses):
        # move there (with an overshoot and come-back on every joint: the backlash changes side)
        over = goals[k] + np.array([0.03, 0.03, 0.005, 0.1, 0.08, 0.08]) * np.sign(rng.normal(size=6))
        for s in np.linspace(0.0, 1.0, 60)[1:]:
            path.append(goals[k - 1] + s * (over - goals[k - 1]))
        for s in np.linspace(0.0, 1.0, 20)[1:]:
            path.append(over + s * (goals[k] - over))
        held.append(len(path) - 1)
    held = [0, *held]
    return np.asarray(path), np.asarray(held)


def _touches(rng, truth, ecm_T_rcm, T_setup, n_poses, rolls):
    """Touches of a robot whose reported joints follow the path of :func:`_session` and whose tool
    is where ``truth`` (the correction's own model) puts it."""
    kin = psm_for_tool(TOOL)
    tip = jaw_tip_psm(TOOL)
    q_rep, held = _session(rng, n_poses, rolls)
    lead = truth.leads(q_rep)
    g_rcm = ecm_T_rcm[:3, :3].T @ GRAVITY_CART  # the cart frame is the ECM's here (cart_T_ecm = I)
    true_poses = [T_setup @ ecm_T_rcm @ truth.rcm_T_tool(q_rep[i], g_rcm, lead[i]) for i in held]
    true_tip = np.stack([T[:3, :3] @ tip + T[:3, 3] for T in true_poses])
    touches = Touches(
        p_s=true_tip,  # the task frame is the camera's (c_T_s = I) and the camera the ECM's (ecm_T_c = I)
        ecm_T_psm=np.stack([ecm_T_rcm @ kin.fk(q_rep[i]) for i in held]),
        joints=q_rep[held],
        cart_T_ecm=np.broadcast_to(np.eye(4), (len(held), 4, 4)).copy(),
        joint_stream=q_rep,
        stream_index=held,
    )
    return touches, kin, tip


def test_the_correction_holds_where_it_was_not_fitted(rng):
    truth = _robot(rng)
    ecm_T_rcm = random_transform(rng, 0.01)
    ecm_T_rcm[:3, 3] += [0.0, 0.0, 0.08]
    T_setup = np.eye(4)  # the setup joints' rigid error (the paper's c_T_ck): 2 deg, 20 mm
    T_setup[:3, :3] = Rotation.from_rotvec(np.deg2rad(2.0) * _unit(rng)).as_matrix()
    T_setup[:3, 3] = 0.02 * _unit(rng)
    touches, kin, tip = _touches(rng, truth, ecm_T_rcm, T_setup, 40, touch_rolls(40))
    fit, test = range(24), range(24, 40)
    res = fit_pose_correction(np.eye(4), np.eye(4), touches, tip, kin, fit=fit, test=test)
    uncorrected = res.uncorrected_heldout_mm.mean()
    # the rigid fit on the same touches, held out the same way
    rep = p_ck_reported(np.eye(4), touches.ecm_T_psm, tip)
    rigid = api_correction(rep, touches.p_s, fit=fit, test=test)
    # measured over seeds 0-5: held out 0.22-0.68 mm (the priors hold the fit back from the last few
    # tenths), rigid 1.5-4.4 mm (2.3 to 9 times as much), uncorrected about 20 mm
    assert res.heldout_mean_mm < 0.8, (res.heldout_mean_mm, rigid.heldout_mean_mm)
    assert rigid.heldout_mean_mm > 2 * res.heldout_mean_mm
    assert uncorrected > 5.0
    # the backlash is seen: the outer joints' half-widths within 35 % of the drawn ones, the wrist's
    # (a 9 mm lever: weakly seen) within 60 % (measured on seed 0: 4-11 % and 11-46 %)
    np.testing.assert_allclose(res.joint.half_widths[:2], truth.half_widths[:2], rtol=0.35)
    np.testing.assert_allclose(res.joint.half_widths[2:], truth.half_widths[2:], rtol=0.6)


def test_touch_rolls_span_the_range_in_any_prefix():
    r = np.degrees(touch_rolls(16))
    assert r[0] == pytest.approx(-150.0) and r[1] == pytest.approx(150.0)
    assert len(set(np.round(r, 6))) == 16
    for k in (4, 8):  # the fit set and its first half turn the instrument over the whole range
        gaps = np.diff(np.sort(r[:k]))
        assert gaps.max() <= 300.0 / (k - 1) * 2.0
    assert touch_rolls(0).size == 0


def test_a_correction_written_before_the_wrist_backlash_and_wobble_still_reads():
    kin = psm_for_tool(TOOL)
    old = {
        "offset": [0.001, -0.002, 0.003],
        "scale": [0.01, 0.0, -0.02],
        "sag_per_m": 0.05,
        "tip_offset": [0.0, 0.0, 0.001],
        "backlash": [0.004, 0.002],
    }
    J = JointCorrection.from_dict(kin, old)
    assert not J.wobble.any() and not J.wrist_backlash.any()
    back = JointCorrection.from_dict(kin, J.to_dict())
    np.testing.assert_allclose(back.vector(), J.vector())
    assert JointCorrection.from_vector(kin, np.r_[J.vector()[:12]]).vector().size == JointCorrection.SIZE
    with pytest.raises(ValueError, match="out of range"):
        JointCorrection.from_dict(kin, {**J.to_dict(), "wobble": [[0.2, 0.0], [0.0, 0.0], [0.0, 0.0]]})


def test_a_start_at_the_identity_is_fitted_not_returned(rng):
    """A registration made from the touches themselves leaves the rigid part at the identity: the
    fit must still move (it once stopped after 2 evaluations, the trust region 1e-13 of the start)."""
    truth = _robot(rng)
    ecm_T_rcm = np.eye(4)
    ecm_T_rcm[:3, 3] = [0.0, 0.0, 0.08]
    touches, kin, tip = _touches(rng, truth, ecm_T_rcm, np.eye(4), 32, touch_rolls(32))
    fit, test = range(20), range(20, 32)
    rep = p_ck_reported(np.eye(4), touches.ecm_T_psm, tip)
    rigid = api_correction(rep, touches.p_s, fit=fit, test=test)
    from dvstear.calibration.api_correction import kabsch_umeyama

    start = kabsch_umeyama(rep, rep)  # the identity to rounding (1e-17), as such a registration gives
    res = fit_pose_correction(np.eye(4), np.eye(4), touches, tip, kin, fit=fit, test=test, start_c_T_ck=start)
    assert np.abs(res.joint.vector()).max() > 0.0
    assert res.heldout_mean_mm < 0.5 * rigid.heldout_mean_mm, (res.heldout_mean_mm, rigid.heldout_mean_mm)


def test_few_touches_on_a_non_rigid_robot_are_all_kept():
    """Eight touches a few millimetres off any rigid fit (the robot, not a slip) are all kept, over
    40 robots; a touch 12 mm off (a wrong fiducial) among them is set aside."""
    for seed in range(40):
        rng = np.random.default_rng(seed)
        T_true = random_transform(rng, 0.03)
        p_rep = rng.uniform(-0.04, 0.04, (8, 3)) + [0, 0, 0.12]
        bend = 0.0013 * rng.normal(size=(8, 3))  # about 2.1 mm at a touch (a real PSM: 2.18 mean, 4.97 max)
        p_act = p_rep @ T_true[:3, :3].T + T_true[:3, 3] + bend
        res = api_correction(p_rep, p_act)
        assert res.inliers == list(range(8)), seed
        p_act[5] += [0.0, 0.012, 0.0]
        res = api_correction(p_rep, p_act)
        assert res.inliers == [0, 1, 2, 3, 4, 6, 7], seed


def test_the_guard_holds_the_correction_at_the_touches_and_gives_the_rigid_one_far_away(rng):
    """Guarded (:func:`guard_pose_correction`): at the touches the pose correction as fitted; 5 cm
    beyond their region exactly the rigid correction's pose; between, between the two."""
    from dvstear.calibration.kinematic_correction import guard_pose_correction
    from dvstear.geometry.transforms import invert

    truth = _robot(rng)
    ecm_T_rcm = random_transform(rng, 0.01)
    ecm_T_rcm[:3, 3] += [0.0, 0.0, 0.08]
    touches, kin, tip = _touches(rng, truth, ecm_T_rcm, np.eye(4), 24, touch_rolls(24))
    rep = p_ck_reported(np.eye(4), touches.ecm_T_psm, tip)
    rigid = api_correction(rep, touches.p_s)
    pose = fit_pose_correction(np.eye(4), np.eye(4), touches, tip, kin, start_c_T_ck=rigid.c_T_ck)
    guarded = guard_pose_correction(pose, rigid.c_T_ck, np.eye(4), touches)
    cart = np.eye(4)

    def corrected(corr, c_T_ck, q):
        ecm_T_psm = ecm_T_rcm @ kin.fk(q)
        return c_T_ck @ corr.ecm_T_psm(ecm_T_psm, q, cart)

    for i in range(0, len(touches), 5):  # at the touches: unchanged
        q = touches.joints[i]
        np.testing.assert_allclose(corrected(guarded.joint, pose.c_T_ck, q), corrected(pose.joint, pose.c_T_ck, q))
    far = touches.joints[0].copy()
    far[2] += 0.2  # 20 cm further in: beyond the region, its margin and the fade
    assert guarded.joint.support is not None and guarded.joint.support.weight(kin.fk(far)[:3, 3]) == 0.0
    np.testing.assert_allclose(
        corrected(guarded.joint, pose.c_T_ck, far), rigid.c_T_ck @ ecm_T_rcm @ kin.fk(far), atol=1e-12
    )
    # written into a rig and read back: the same guard
    back = JointCorrection.from_dict(kin, guarded.joint.to_dict())
    np.testing.assert_allclose(corrected(back, pose.c_T_ck, far), corrected(guarded.joint, pose.c_T_ck, far))
    assert invert(back.rigid_rcm) is not None


def test_unphysical_fits_are_said():
    """A fitted parameter on the mechanism's bound, or far outside its prior, is flagged (item 7 of
    issue 28: the rig records the flags, the verdict notes them); a zero sag or backlash is not."""
    from dvstear.calibration.kinematic_correction import PARAM_BOUNDS, PRIOR_STD, parameter_flags

    assert parameter_flags(np.zeros(JointCorrection.SIZE)) == ()
    x = np.zeros(JointCorrection.SIZE)
    x[6] = PARAM_BOUNDS[6, 1]  # the sag at its upper bound
    x[0] = 4.0 * PRIOR_STD[0]  # a yaw offset of 4 prior deviations
    flags = parameter_flags(x)
    assert len(flags) == 2
    assert any("sag" in f and "bound" in f for f in flags) and any("yaw offset" in f and "prior" in f for f in flags)
