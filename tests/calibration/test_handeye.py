"""Hand-eye calibration: the equation's direction on ground truth, robustness, and real data sets."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dvstear.calibration.handeye import chain_spread, hand_eye, motion_errors, solve_ax_xb
from dvstear.calibration.intrinsics import CalibrationError
from dvstear.geometry import PoseSeries, invert, transform_error, transform_from_pq_xyzw
from tests.conftest import random_transform, shared_data

OPENCV_METHODS = {
    "Tsai": cv2.CALIB_HAND_EYE_TSAI,
    "Park": cv2.CALIB_HAND_EYE_PARK,
    "Horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "Andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "Daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


def opencv_hand_eye(hand, cam, method):
    R, t = cv2.calibrateHandEye(
        [h[:3, :3] for h in hand],
        [h[:3, 3] for h in hand],
        [c[:3, :3] for c in cam],
        [c[:3, 3] for c in cam],
        method=method,
    )
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, t.ravel()
    return X


def _synthetic(rng, n=31):
    ecm_T_c = random_transform(rng, 0.01)
    cart_T_s = random_transform(rng, 0.3)
    cart_T_ecm = np.stack([random_transform(rng, 0.2) for _ in range(n)])
    c_T_s = np.stack([invert(ecm_T_c) @ invert(T) @ cart_T_s for T in cart_T_ecm])
    return ecm_T_c, cart_T_ecm, c_T_s


def _perturb(rng, T, mm, deg):
    N = np.eye(4)
    N[:3, :3] = Rotation.from_rotvec(np.radians(rng.normal(0, deg, 3))).as_matrix()
    N[:3, 3] = rng.normal(0, mm * 1e-3, 3)
    return T @ N


def test_direction_of_the_equation_on_ground_truth(rng):
    """B X = X A holds for X = ecm_T_c, and the paper's A X = X B holds for inv(X) (system.md s5)."""
    X, hand, cam = _synthetic(rng)
    for i, j in [(0, 1), (3, 7), (10, 20)]:
        B = invert(hand[i]) @ hand[j]
        A = cam[i] @ invert(cam[j])
        np.testing.assert_allclose(B @ X, X @ A, atol=1e-12)
        np.testing.assert_allclose(A @ invert(X), invert(X) @ B, atol=1e-12)
        assert np.abs(A @ X - X @ B).max() > 1e-3  # the other reading is simply wrong


@pytest.mark.slow
def test_exact_recovery_and_linear_solver(rng):
    X, hand, cam = _synthetic(rng)
    result = hand_eye(hand, cam)
    dist, ang = transform_error(result.hand_T_cam, X)
    assert dist < 1e-9 and ang < 1e-9
    assert result.inlier_poses == list(range(31))
    A = [invert(hand[0]) @ hand[k] for k in (1, 2, 3)]
    B = [cam[0] @ invert(cam[k]) for k in (1, 2, 3)]
    dist, ang = transform_error(solve_ax_xb(A, B), X)
    assert dist < 1e-9 and ang < 1e-9


@pytest.mark.slow
def test_eye_to_hand(rng):
    base_T_cam = random_transform(rng, 0.5)
    hand_T_target = random_transform(rng, 0.05)
    base_T_hand = np.stack([random_transform(rng, 0.3) for _ in range(20)])
    cam_T_target = np.stack([invert(base_T_cam) @ h @ hand_T_target for h in base_T_hand])
    result = hand_eye(base_T_hand, cam_T_target, eye_to_hand=True)
    dist, ang = transform_error(result.hand_T_cam, base_T_cam)
    assert dist < 1e-9 and ang < 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("outlier_fraction", [0.0, 0.1, 0.2, 0.3])
def test_noise_and_outliers_ours_stays_accurate(rng, outlier_fraction):
    X, hand, cam = _synthetic(rng, 31)
    cam = np.stack([_perturb(rng, c, 0.3, 0.1) for c in cam])  # registration noise
    n_out = round(outlier_fraction * len(cam))
    for k in rng.choice(len(cam), n_out, replace=False):
        cam[k] = _perturb(rng, cam[k], 40.0, 8.0)  # a wrong registration
    ours = hand_eye(hand, cam)
    dist, ang = transform_error(ours.hand_T_cam, X)
    assert dist < 0.6e-3 and np.degrees(ang) < 0.1, (dist, np.degrees(ang))
    if n_out:
        best = min(transform_error(opencv_hand_eye(hand, cam, m), X)[0] for m in OPENCV_METHODS.values())
        assert best > 2 * dist  # outliers break OpenCV's least-squares methods


@pytest.mark.slow
def test_held_out_motions(rng):
    _X, hand, cam = _synthetic(rng, 41)
    cam = np.stack([_perturb(rng, c, 0.2, 0.05) for c in cam])
    fit = hand_eye(hand[:31], cam[:31])
    mm, deg = motion_errors(fit.hand_T_cam, hand[31:], cam[31:], [(i, i + 1) for i in range(9)] + [(0, 9)])
    assert mm.mean() < 1.0 and deg.mean() < 0.2


def test_degenerate_and_too_few(rng):
    X, hand, cam = _synthetic(rng, 3)
    with pytest.raises(CalibrationError, match="at least 3 poses"):
        hand_eye(hand[:2], cam[:2])
    with pytest.raises(CalibrationError, match="as many"):
        hand_eye(hand, cam[:2])
    # pure translations: rotation about no axis at all
    hand_t = np.stack([np.eye(4) for _ in range(5)])
    for k, T in enumerate(hand_t):
        T[:3, 3] = [0.01 * k, 0.02 * k, 0.0]
    cam_t = np.stack([invert(X) @ invert(h) for h in hand_t])
    with pytest.raises(CalibrationError):
        hand_eye(hand_t, cam_t)


def _assert_no_worse_than_opencv(hand, cam, eye_to_hand, capsys, name):
    ours = hand_eye(hand, cam, eye_to_hand=eye_to_hand)
    P = invert(hand) if eye_to_hand else hand
    idx = ours.inlier_poses
    o_mm, o_deg = chain_spread(ours.hand_T_cam, P[idx], cam[idx])
    rows = [f"{name}: ours {o_mm:.3f} mm / {o_deg:.3f} deg on {len(idx)} of {len(P)} poses"]
    best_mm = best_deg = np.inf
    for method_name, method in OPENCV_METHODS.items():
        for label, (hh, cc) in (("all pairs", (P, cam)), ("our inliers", (P[idx], cam[idx]))):
            mm, deg = chain_spread(opencv_hand_eye(hh, cc, method), P[idx], cam[idx])
            rows.append(f"  OpenCV {method_name} ({label}): {mm:.3f} mm / {deg:.3f} deg")
            best_mm, best_deg = min(best_mm, mm), min(best_deg, deg)
    with capsys.disabled():
        print("\n" + "\n".join(rows))
    assert o_mm <= best_mm + 1e-3
    assert o_deg <= best_deg + 5e-3


@pytest.mark.slow
def test_real_camodocal_pairs(capsys):
    root = shared_data("real", "handeye_camodocal_example")
    fs = cv2.FileStorage(str(root / "TransformPairsInput.yml"), cv2.FILE_STORAGE_READ)
    n = int(fs.getNode("frameCount").real())
    base_T_ee = np.stack([fs.getNode(f"T1_{i}").mat() for i in range(n)])
    cam_T_tag = np.stack([fs.getNode(f"T2_{i}").mat() for i in range(n)])
    fs.release()
    # a fixed camera watching a tag on the arm: eye-to-hand (SOURCE.txt)
    _assert_no_worse_than_opencv(base_T_ee, cam_T_tag, True, capsys, "camodocal")


@pytest.mark.slow
def test_real_eth_robot_arm_with_time_interpolation(capsys):
    root = shared_data("real", "ethz_handeye_robot_arm_real")
    arm = np.loadtxt(root / "robot_arm_complete_bag_color_and_ir_base_link_sr300_hinge.csv", delimiter=",")
    eye = np.loadtxt(root / "robot_arm_complete_bag_color_and_ir_target_ir.csv", delimiter=",")
    stamps = np.round(arm[:, 0] * 1e9).astype(np.int64)
    series = PoseSeries(stamps, transform_from_pq_xyzw(arm[:, 1:4], arm[:, 4:8]))
    chosen = eye[::40]
    t_ns = np.round(chosen[:, 0] * 1e9).astype(np.int64)
    keep = (t_ns >= stamps[0]) & (t_ns <= stamps[-1])
    base_T_hand = series.at(t_ns[keep])  # the 50 Hz arm interpolated at the 30 Hz camera stamps
    cam_T_target = invert(transform_from_pq_xyzw(chosen[keep, 1:4], chosen[keep, 4:8]))
    assert len(base_T_hand) >= 40
    _assert_no_worse_than_opencv(base_T_hand, cam_T_target, False, capsys, "ETH robot arm")


@pytest.mark.slow
def test_fit_hand_eye_with_its_one_definition_of_held_out(rng):
    """The workflow the CLI, the twin's calibration and the UI call: fit on 31, test on 10 motions."""
    from dvstear.calibration.handeye import fit_hand_eye, heldout_motions

    assert heldout_motions(10) == [(i, i + 1) for i in range(9)] + [(0, 9)]
    assert heldout_motions(2) == [(0, 1)] and heldout_motions(1) == []
    X, hand, cam = _synthetic(rng, 41)
    cam = np.stack([_perturb(rng, c, 0.2, 0.05) for c in cam])
    fitted = fit_hand_eye(hand[:31], cam[:31], hand[31:], cam[31:])
    dist, ang = transform_error(fitted.hand_T_cam, X)
    assert dist < 1e-3 and np.degrees(ang) < 0.2
    ref_mm, ref_deg = motion_errors(fitted.hand_T_cam, hand[31:], cam[31:], heldout_motions(10))
    np.testing.assert_allclose(fitted.heldout_mm, ref_mm)
    np.testing.assert_allclose(fitted.heldout_deg, ref_deg)
    doc = fitted.errors()
    assert doc["fit_poses"] == 31 and doc["heldout_motions"] == 10
    assert doc["heldout_mm"] == pytest.approx(ref_mm.mean()) and doc["heldout_mm"] < 1.0
    alone = fit_hand_eye(hand[:31], cam[:31])
    assert alone.heldout_mm.size == 0 and "heldout_mm" not in alone.errors()


def test_parallel_axes_under_noise_are_refused_with_what_to_add(rng):
    """Rotations about one axis with 0.5 mm / 0.05 deg of noise: refused (it used to pass, 100 mm off)."""
    from dvstear.calibration.handeye import check_motion_axes

    X = random_transform(rng, 0.01)
    cart_T_s = random_transform(rng, 0.3)
    hand = []
    for k in range(12):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.08 * k]).as_matrix()  # yaw only
        T[:3, 3] = [0.01 * np.sin(k), 0.01 * np.cos(k), 0.002 * k]
        hand.append(T)
    hand = np.stack(hand)
    cam = np.stack([_perturb(rng, invert(X) @ invert(h) @ cart_T_s, 0.5, 0.05) for h in hand])
    with pytest.raises(CalibrationError, match=r"about nearly one axis.*add poses rotated about another axis"):
        hand_eye(hand, cam)
    # the synthetic tours of the other tests spread their axes widely
    _X, hand_ok, _cam = _synthetic(rng, 31)
    assert check_motion_axes(hand_ok, [(i, i + 1) for i in range(30)]) > 0.3
