"""API error correction (paper section II-D): a rigid ``c_T_ck`` in camera coordinates from touched fiducials.

The tool tip touches known fiducials; their actual positions come from scene registration
(``p_c_actual = c_T_s @ p_s``) and the robot's reported ones from its kinematics
(``p_c_reported = inv(ecm_T_c) @ ecm_T_psm @ p_psm``). ``c_T_ck`` solves
``p_c_actual = c_T_ck @ p_c_reported`` in the least-squares sense (Kabsch 1976 / Umeyama 1991,
without scale) over every touch, less those that a slip or a wrong fiducial put further off than
the robot's physics can (:func:`api_correction`). The paper fits 8
points and tests on 8 others; :func:`api_correction` does the same when given a split.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.calibration.intrinsics import CalibrationError
from dvstear.geometry.transforms import transform_points

Array = NDArray[np.float64]

__all__ = ["OUTLIER_MM", "ApiCorrectionResult", "api_correction", "api_correction_from_touches", "kabsch_umeyama"]


def kabsch_umeyama(p_from: ArrayLike, p_to: ArrayLike) -> Array:
    """Rigid ``to_T_from`` minimising ``sum |p_to - T p_from|^2`` (no scale). Points (N, 3), N >= 3."""
    a = np.asarray(p_from, dtype=np.float64)
    b = np.asarray(p_to, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 3:
        raise CalibrationError(f"need matching (N, 3) point sets with N >= 3, got {a.shape} and {b.shape}")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    H = (a - ca).T @ (b - cb)  # Umeyama 1991, eq. 38 (covariance, unscaled)
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    if S[1] < 1e-12 * max(S[0], 1e-300):
        raise CalibrationError("points are collinear: the rotation is not determined")
    D = np.diag([1.0, 1.0, d])  # eq. 39: a rotation, never a reflection
    R = Vt.T @ D @ U.T
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = cb - R @ ca  # eq. 41
    return out


@dataclass(frozen=True)
class ApiCorrectionResult:
    """``c_T_ck`` (the paper's ``T_cor``: maps points of the camera frame as the kinematics see it,
    ``ck``, into the camera frame ``c``: reported onto actual), inliers and errors (mm)."""

    c_T_ck: Array
    inliers: list[int]
    fit_residual_mm: Array
    heldout_residual_mm: Array
    uncorrected_heldout_mm: Array

    @property
    def heldout_mean_mm(self) -> float:
        return float(np.mean(self.heldout_residual_mm)) if self.heldout_residual_mm.size else float("nan")


def _apply(T: Array, p: Array) -> Array:
    return transform_points(T, p)


#: a touch further than this from where the other touches' rigid fit puts it (leave-one-out, mm)
#: is a slip or a wrong fiducial whatever the others say: a real PSM's non-rigid error leaves at
#: most about 5 mm after the best rigid fit (507 tracked poses, max 4.97 mm, ``dvrk-errors.md``), a
#: leave-one-out prediction at the edge of 7 touches adds up to half of that again (measured), a
#: careful touch well under 1 mm (the paper's Table IV); a wrong fiducial is a pad spacing off
OUTLIER_MM = 8.0
#: below that, a touch is an outlier only if it is also over this (mm) and :data:`OUTLIER_RATIO`
#: times the others' typical (median) leave-one-out error: a slip on a robot whose other touches
#: agree closely. A robot whose every touch is millimetres off a rigid fit has no outlier, only a
#: large error.
OUTLIER_FLOOR_MM = 3.0
OUTLIER_RATIO = 4.0
#: the most touches the correction may set aside (a larger share disagreeing is a failed collection)
MAX_OUTLIER_SHARE = 0.25


def _leave_one_out(a: Array, b: Array, idx: NDArray[np.intp]) -> Array:
    """Each point's distance from where the rigid fit of the others (in ``idx``) puts it (m)."""
    out = np.empty(idx.size)
    for k, i in enumerate(idx):
        rest = idx[idx != i]
        out[k] = float(np.linalg.norm(_apply(kabsch_umeyama(a[rest], b[rest]), a[i : i + 1])[0] - b[i]))
    return out


def api_correction(
    p_c_reported: ArrayLike,
    p_c_actual: ArrayLike,
    fit: Sequence[int] | None = None,
    test: Sequence[int] | None = None,
    threshold_mm: float = OUTLIER_MM,
    iterations: int | None = None,
    seed: int | None = None,
) -> ApiCorrectionResult:
    """Fit ``c_T_ck`` on the ``fit`` points (default: all), report residuals on the ``test`` points.

    Every fit point is kept unless it is an outlier by the physics: its distance from the rigid fit
    of the other points (leave-one-out) exceeds ``threshold_mm`` (:data:`OUTLIER_MM`: more than a
    real PSM's non-rigid error and a touch's error together leave), or exceeds
    :data:`OUTLIER_FLOOR_MM` and :data:`OUTLIER_RATIO` times the others' median (a slip among touches
    that agree closely). Outliers go one at a time, the worst first, at most a quarter of the points.

    Not a RANSAC on a distance threshold: on a robot that is not rigid, three touches need not agree
    within any small threshold, and a consensus of a few then throws good touches out (measured with
    8 randomly placed touches on the twin: 2.89 mm held out against 2.55 mm for the plain
    least-squares fit of all of them). (``iterations`` and ``seed`` are accepted for callers of the
    RANSAC this replaced; nothing is random any more.)
    """
    del iterations, seed
    rep = np.asarray(p_c_reported, dtype=np.float64).reshape(-1, 3)
    act = np.asarray(p_c_actual, dtype=np.float64).reshape(-1, 3)
    if rep.shape != act.shape:
        raise CalibrationError(f"{len(rep)} reported but {len(act)} actual points")
    if not (np.isfinite(rep).all() and np.isfinite(act).all()):
        raise CalibrationError("points contain NaN or infinite values")
    fit_idx = np.arange(len(rep)) if fit is None else np.asarray(fit, dtype=int)
    test_idx = np.zeros(0, dtype=int) if test is None else np.asarray(test, dtype=int)
    if fit_idx.size < 3:
        raise CalibrationError(f"API correction needs at least 3 touched points to fit, got {fit_idx.size}")
    a, b = rep[fit_idx], act[fit_idx]
    spread = np.linalg.svd(b - b.mean(axis=0), compute_uv=False) / np.sqrt(len(b))
    if spread[1] < 1e-3:  # under a millimetre across the line through them
        raise CalibrationError(
            f"the {fit_idx.size} fit points lie on a line (spread {spread[0] * 1e3:.1f} mm along it, "
            f"{spread[1] * 1e3:.2f} mm across): the rotation of c_T_ck is not determined. Touch fiducials "
            "spread over the task, not along one edge"
        )
    thr = threshold_mm * 1e-3
    inl = np.arange(fit_idx.size)
    max_out = int(MAX_OUTLIER_SHARE * fit_idx.size)
    while inl.size > 4:  # leave-one-out needs 3 points left to fit, and one more to judge by
        loo = _leave_one_out(a, b, inl)
        k = int(np.argmax(loo))
        slip = False
        if loo[k] > OUTLIER_FLOOR_MM * 1e-3:  # the others' own agreement, without the candidate
            others = _leave_one_out(a, b, np.delete(inl, k))
            slip = loo[k] > OUTLIER_RATIO * float(np.median(others))
        if not (loo[k] > thr or slip):
            break
        if fit_idx.size - inl.size >= max_out:
            raise CalibrationError(
                f"more than {max_out} of the {fit_idx.size} touched points are over {threshold_mm:g} mm from "
                "where the others put them; re-touch the fiducials (is the tool's tip the touching point, "
                "the right fiducial touched, the ECM still?)"
            )
        inl = np.delete(inl, k)
    c_T_ck = kabsch_umeyama(a[inl], b[inl])
    fit_res = np.linalg.norm(_apply(c_T_ck, a) - b, axis=1) * 1e3
    held = np.linalg.norm(_apply(c_T_ck, rep[test_idx]) - act[test_idx], axis=1) * 1e3
    raw = np.linalg.norm(rep[test_idx] - act[test_idx], axis=1) * 1e3
    return ApiCorrectionResult(c_T_ck, [int(fit_idx[i]) for i in inl], fit_res, held, raw)


def api_correction_from_touches(
    ecm_T_c: ArrayLike,
    c_T_s: ArrayLike,
    ecm_T_psm: ArrayLike,
    p_s: ArrayLike,
    tip_psm: ArrayLike,
    fit: Sequence[int] | None = None,
    test: Sequence[int] | None = None,
    threshold_mm: float = OUTLIER_MM,
) -> ApiCorrectionResult:
    """The paper's API correction from fiducial touches, for one camera.

    Parameters
    ----------
    ecm_T_c: (4, 4) the hand-eye of this camera (metres).
    c_T_s: (4, 4) the registration of the task in this camera.
    ecm_T_psm: (N, 4, 4) ``measured_cp`` of the PSM at each touch.
    p_s: (N, 3) the touched fiducials in the task frame (metres).
    tip_psm: (3,) the touching point in the tool frame (the fitted tool's jaw tip,
        :func:`dvstear.kinematics.tools.jaw_tip_psm`).
    fit, test: indices of the touches to fit and to hold out (default: all fitted, none held out).
    """
    from dvstear.chain import p_c_actual, p_ck_reported

    rep = p_ck_reported(ecm_T_c, np.asarray(ecm_T_psm, dtype=np.float64).reshape(-1, 4, 4), tip_psm)
    act = p_c_actual(c_T_s, np.asarray(p_s, dtype=np.float64).reshape(-1, 3))
    return api_correction(rep, act, fit, test, threshold_mm=threshold_mm)
