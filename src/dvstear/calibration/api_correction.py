"""API error correction (paper section II-D): a rigid ``T_cor`` in camera coordinates from touched fiducials.

The tool tip touches known fiducials; their actual positions come from scene registration
(``p_c_actual = c_T_s @ p_s``) and the robot's reported ones from its kinematics
(``p_c_reported = inv(ecm_T_c) @ ecm_T_psm @ p_psm``). ``T_cor`` solves
``p_c_actual = T_cor @ p_c_reported`` in the least-squares sense (Kabsch 1976 / Umeyama 1991,
without scale), inside RANSAC so that a mistouched fiducial does not spoil it. The paper fits 8
points and tests on 8 others; :func:`api_correction` does the same when given a split.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.calibration.intrinsics import CalibrationError

Array = NDArray[np.float64]

__all__ = ["ApiCorrectionResult", "api_correction", "api_correction_from_touches", "kabsch_umeyama"]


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
    """``T_cor`` = ``c_T_ck`` (maps points of the camera frame as the kinematics see it, ``ck``, into
    the camera frame ``c``: reported onto actual), inliers and errors (mm)."""

    T_cor: Array
    inliers: list[int]
    fit_residual_mm: Array
    heldout_residual_mm: Array
    uncorrected_heldout_mm: Array

    @property
    def c_T_ck(self) -> Array:
        return self.T_cor

    @property
    def heldout_mean_mm(self) -> float:
        return float(np.mean(self.heldout_residual_mm)) if self.heldout_residual_mm.size else float("nan")


def _apply(T: Array, p: Array) -> Array:
    return p @ T[:3, :3].T + T[:3, 3]


def api_correction(
    p_c_reported: ArrayLike,
    p_c_actual: ArrayLike,
    fit: Sequence[int] | None = None,
    test: Sequence[int] | None = None,
    threshold_mm: float = 2.0,
    iterations: int = 500,
    seed: int = 0,
) -> ApiCorrectionResult:
    """Fit ``T_cor`` on the ``fit`` points (default: all), report residuals on the ``test`` points."""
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
            f"{spread[1] * 1e3:.2f} mm across): the rotation of T_cor is not determined. Touch fiducials "
            "spread over the task, not along one edge"
        )
    rng = np.random.default_rng(seed)
    thr = threshold_mm * 1e-3
    best: Array | None = None
    best_count, best_err = -1, np.inf
    samples = [rng.choice(fit_idx.size, 3, replace=False) for _ in range(iterations if fit_idx.size > 3 else 1)]
    # three touches of a robot that is not rigid need not agree within the threshold even with no
    # mistouch among them: the threshold doubles (to 4 times, at most) until a consensus appears
    for thr_try in (thr, 2 * thr, 4 * thr):
        for sample in samples:
            try:
                T = kabsch_umeyama(a[sample], b[sample])
            except CalibrationError:
                continue
            err = np.linalg.norm(_apply(T, a) - b, axis=1)
            count = int(np.sum(err < thr_try))
            if count > best_count or (count == best_count and err[err < thr_try].sum() < best_err):
                best, best_count, best_err = T, count, float(err[err < thr_try].sum())
        if best is not None and best_count >= min(fit_idx.size, max(3, fit_idx.size // 2)):
            thr = thr_try
            break
    if best is None or best_count < 3:
        raise CalibrationError(
            f"fewer than 3 touched points agree within {4 * threshold_mm:g} mm; re-touch the fiducials "
            "(is the tool's tip the touching point, and the ECM still?)"
        )
    inl = np.flatnonzero(np.linalg.norm(_apply(best, a) - b, axis=1) < thr)
    T_cor = kabsch_umeyama(a[inl], b[inl])
    # A real robot's error is not rigid: over the touches the best rigid fit can leave millimetres,
    # and a threshold below that would keep a handful of "inliers" and fit those alone. The
    # threshold grows to 3 robust standard deviations (1.4826 x the median residual) of the fit,
    # so only a touch far off the others' consensus (a slip, a wrong fiducial) is rejected.
    for _ in range(3):
        res = np.linalg.norm(_apply(T_cor, a) - b, axis=1)
        grown = max(thr, 3.0 * 1.4826 * float(np.median(res)))
        wider = np.flatnonzero(res < grown)
        if wider.size < 3 or np.array_equal(wider, inl):
            break
        inl = wider
        T_cor = kabsch_umeyama(a[inl], b[inl])
    fit_res = np.linalg.norm(_apply(T_cor, a) - b, axis=1) * 1e3
    held = np.linalg.norm(_apply(T_cor, rep[test_idx]) - act[test_idx], axis=1) * 1e3
    raw = np.linalg.norm(rep[test_idx] - act[test_idx], axis=1) * 1e3
    return ApiCorrectionResult(T_cor, [int(fit_idx[i]) for i in inl], fit_res, held, raw)


def api_correction_from_touches(
    ecm_T_c: ArrayLike,
    c_T_s: ArrayLike,
    ecm_T_psm: ArrayLike,
    p_s: ArrayLike,
    tip_psm: ArrayLike,
    fit: Sequence[int] | None = None,
    test: Sequence[int] | None = None,
    threshold_mm: float = 2.0,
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
