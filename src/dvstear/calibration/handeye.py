"""Hand-eye calibration: dual quaternions (Daniilidis 1999) inside RANSAC over motion pairs, refined.

Eye-in-hand (the endoscope on the ECM): with robot poses ``base_T_hand(i)`` (``cart_T_ecm``) and
camera-to-target poses ``cam_T_target(i)`` (``c_T_s`` from registration), the target is fixed, so
``base_T_hand(i) @ X @ cam_T_target(i) = base_T_target`` for all i, with ``X = hand_T_cam``
(``ecm_T_c``). For two poses i, j, with the hand motion ``A = inv(base_T_hand(i)) @ base_T_hand(j)``
and the camera motion ``B = cam_T_target(i) @ inv(cam_T_target(j))``::

    A @ X = X @ B

the same letters in this docstring, :func:`solve_ax_xb`, :func:`hand_eye` and :func:`motion_errors`
(``shared/reference/system.md`` s5 discusses the paper's own lettering).
Eye-to-hand (a fixed camera watching a target on the hand) is the same problem with the robot poses
inverted, giving ``X = base_T_cam``.

The linear dual-quaternion solution handles rotation and translation together; RANSAC over motions
rejects outlier poses; a final nonlinear refinement fits ``X`` and the constant ``base_T_target``
jointly to all inlier poses, which minimises exactly the chain inconsistency.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dvstear.calibration.intrinsics import CalibrationError
from dvstear.geometry.dualquat import DualQuaternion
from dvstear.geometry.rotations import average_transforms
from dvstear.geometry.transforms import (
    check_transform,
    invert,
    rotation_angle_between,
    transform_from_rotation_translation,
)

Array = NDArray[np.float64]

__all__ = [
    "GOOD_AXIS_SPREAD",
    "MIN_AXIS_SPREAD",
    "HandEyeFit",
    "HandEyeResult",
    "axis_spread_condition",
    "chain_spread",
    "check_motion_axes",
    "fit_hand_eye",
    "hand_eye",
    "heldout_motions",
    "motion_axis_scatter",
    "motion_errors",
    "solve_ax_xb",
]


def _skew(v: Array) -> Array:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _motion_rows(a_T: Array, b_T: Array) -> Array:
    """The 6 rows one motion ``(A, B)`` adds to Daniilidis' linear system (eq. 31): the scalar parts
    are equal (same screw angle), the vector parts give
    ``[a - b, [a + b]x, 0, 0; a' - b', [a' + b']x, a - b, [a + b]x] (q; q') = 0``."""
    a = DualQuaternion.from_transform(a_T)
    b = DualQuaternion.from_transform(b_T)
    av, bv, adv, bdv = a.real[1:], b.real[1:], a.dual[1:], b.dual[1:]
    top = np.hstack([(av - bv)[:, None], _skew(av + bv), np.zeros((3, 4))])
    bot = np.hstack([(adv - bdv)[:, None], _skew(adv + bdv), (av - bv)[:, None], _skew(av + bv)])
    return np.vstack([top, bot])


def solve_ax_xb(A: Sequence[Array], B: Sequence[Array]) -> Array:
    """``X`` with ``A_k @ X = X @ B_k`` for all k (Daniilidis 1999, linear dual-quaternion solution).

    Needs at least two motions with non-parallel rotation axes.
    """
    return _solve_rows(np.vstack([_motion_rows(a_T, b_T) for a_T, b_T in zip(A, B, strict=True)]))


def _solve_rows(T: Array) -> Array:
    """``X`` from the stacked rows of :func:`_motion_rows` (the null space of eqs. 34-35)."""
    _, s, vt = np.linalg.svd(T, full_matrices=False)
    if s.size >= 7 and s[5] < 1e-9 * max(s[0], 1e-300):
        raise CalibrationError("hand-eye motions are degenerate (rotations about parallel axes?)")
    v7, v8 = vt[6], vt[7]
    u1, w1, u2, w2 = v7[:4], v7[4:], v8[:4], v8[4:]
    # lambda1 v7 + lambda2 v8 with |q| = 1 and q.q' = 0 (eqs. 34-35)
    a = u1 @ w1
    b = u1 @ w2 + u2 @ w1
    c = u2 @ w2
    if abs(a) < 1e-15:
        roots = [-c / b] if abs(b) > 1e-15 else [0.0]
    else:
        disc = max(b * b - 4 * a * c, 0.0)
        roots = [(-b + np.sqrt(disc)) / (2 * a), (-b - np.sqrt(disc)) / (2 * a)]
    best = max(roots, key=lambda s_: s_ * s_ * (u1 @ u1) + 2 * s_ * (u1 @ u2) + u2 @ u2)
    val = best * best * (u1 @ u1) + 2 * best * (u1 @ u2) + u2 @ u2
    lam2 = 1.0 / np.sqrt(val)
    lam1 = best * lam2
    x = lam1 * v7 + lam2 * v8
    return DualQuaternion(x[:4], x[4:]).to_transform()


@dataclass(frozen=True)
class HandEyeResult:
    """``hand_T_cam`` (``ecm_T_c``; eye-to-hand: ``base_T_cam``), the constant ``base_T_target``, the
    inlier poses and motions, and per-motion residuals of ``A X = X B`` (mm, degrees)."""

    hand_T_cam: Array
    base_T_target: Array
    inlier_poses: list[int]
    motions: list[tuple[int, int]]
    inlier_motions: list[int]
    residual_mm: Array
    residual_deg: Array
    eye_to_hand: bool = False

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.residual_mm[self.inlier_motions] ** 2)))

    @property
    def rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.residual_deg[self.inlier_motions] ** 2)))


def _motions(n: int, max_all: int = 60) -> list[tuple[int, int]]:
    if n <= max_all:
        return list(itertools.combinations(range(n), 2))
    return [(i, i + 1) for i in range(n - 1)] + [(i, i + 2) for i in range(n - 2)]


def motion_errors(
    X: Array, hand: Sequence[Array] | Array, cam: Sequence[Array] | Array, motions: Sequence[tuple[int, int]]
) -> tuple[Array, Array]:
    """Per motion: translation (mm) and rotation (deg) mismatch between ``A X`` and ``X B``
    (``A`` the hand's motion, ``B`` the camera's, ``X = hand_T_cam``)."""
    if len(motions) == 0:
        return np.zeros(0), np.zeros(0)
    h, c = np.asarray(hand, dtype=np.float64), np.asarray(cam, dtype=np.float64)
    i, j = np.array(motions, dtype=np.intp).T
    lhs = invert(h[i]) @ h[j] @ X  # A X
    rhs = X @ (c[i] @ invert(c[j]))  # X B
    mm = np.linalg.norm(lhs[:, :3, 3] - rhs[:, :3, 3], axis=1) * 1e3
    return mm, np.degrees(np.asarray(rotation_angle_between(lhs, rhs)))


def chain_spread(X: Array, hand: Sequence[Array], cam: Sequence[Array]) -> tuple[float, float]:
    """Spread of the transform that must stay constant, ``base_T_hand @ X @ cam_T_target``:
    RMS distance (mm) and RMS angle (deg) of the per-pose transforms from their mean."""
    chain = np.asarray(hand, dtype=np.float64) @ X @ np.asarray(cam, dtype=np.float64)
    mean = average_transforms(chain)
    d = np.linalg.norm(chain[:, :3, 3] - mean[:3, 3], axis=1) * 1e3
    a = np.degrees(np.asarray(rotation_angle_between(chain, mean)))
    return float(np.sqrt(np.mean(d**2))), float(np.sqrt(np.mean(a**2)))


#: the motions' rotation axes must spread at least this much (second over first eigenvalue of their
#: angle-weighted scatter; 0.02 is about 8 degrees between two axes). Below it noise decides the
#: translation along the common axis: 0.5 mm of noise on parallel axes gave a hand-eye 104 mm off.
MIN_AXIS_SPREAD = 0.02
#: rotation axes spread this much or more (about 25 degrees between two): a well-posed hand-eye
GOOD_AXIS_SPREAD = 0.2


def axis_spread_condition(spread: float) -> str:
    """What an operator is told of a collection's rotation-axis spread so far."""
    if spread >= GOOD_AXIS_SPREAD:
        return "good"
    if spread >= MIN_AXIS_SPREAD:
        return "weak: rotate about another axis"
    return "degenerate so far"


def motion_axis_scatter(base_T_hand: Sequence[Array] | Array, pairs: Sequence[tuple[int, int]]) -> tuple[Array, Array]:
    """Eigenvalues (ascending) and eigenvectors (columns, in the hand frame) of ``sum(angle * axis axis^T)``
    over the hand's motions ``pairs``: how much the motion set rotates about each direction."""
    M = np.zeros((3, 3))
    for i, j in pairs:
        rv = Rotation.from_matrix((invert(base_T_hand[i]) @ base_T_hand[j])[:3, :3]).as_rotvec()
        angle = float(np.linalg.norm(rv))
        if angle > np.radians(0.5):
            axis = rv / angle
            M += angle * np.outer(axis, axis)
    w, v = np.linalg.eigh(M)
    return w, v


def check_motion_axes(base_T_hand: Sequence[Array] | Array, pairs: Sequence[tuple[int, int]]) -> float:
    """Refuse motions whose rotation axes do not span two directions (under noise); returns the spread.

    The spread is the second over the first eigenvalue of ``sum(angle * axis axis^T)`` over the hand's
    motions (in the hand frame); 0 for rotations about one axis, 1 for axes in a plane or beyond.
    """
    w, v = motion_axis_scatter(base_T_hand, pairs)
    if w[-1] <= 0.0:
        raise CalibrationError("the hand never rotates: hand-eye needs ECM poses rotated about two different axes")
    spread = float(w[-2] / w[-1])
    if spread < MIN_AXIS_SPREAD:
        axis = v[:, -1] * np.sign(v[np.argmax(np.abs(v[:, -1])), -1])
        raise CalibrationError(
            f"the hand's rotations are about nearly one axis ({np.array2string(axis, precision=2)} in the hand "
            f"frame; spread {spread:.4f} < {MIN_AXIS_SPREAD}): add poses rotated about another axis (pitch the "
            "ECM if you yawed it, roll it, or both)"
        )
    return spread


def _refine(
    X: Array, hand: Sequence[Array] | Array, cam: Sequence[Array] | Array, scale_mm: float, scale_deg: float
) -> tuple[Array, Array]:
    """Joint least squares of X and Y = base_T_target: Y = hand_i X cam_i for every pose."""
    chain = np.stack([h @ X @ c for h, c in zip(hand, cam, strict=True)])
    Y = average_transforms(chain)

    def unpack(p: Array) -> tuple[Array, Array]:
        x = transform_from_rotation_translation(Rotation.from_rotvec(p[:3]).as_matrix(), p[3:6])
        y = transform_from_rotation_translation(Rotation.from_rotvec(p[6:9]).as_matrix(), p[9:12])
        return x, y

    h, c = np.asarray(hand, dtype=np.float64), np.asarray(cam, dtype=np.float64)

    def residual(p: Array) -> Array:
        x, y = unpack(p)
        pred = h @ x @ c
        dt = (pred[:, :3, 3] - y[:3, 3]) * 1e3 / scale_mm
        dr = np.degrees(Rotation.from_matrix(y[:3, :3].T @ pred[:, :3, :3]).as_rotvec()) / scale_deg
        # per pose its translation then its rotation, as the residual has always been ordered
        return np.hstack([dt, dr]).ravel()

    p0 = np.concatenate(
        [Rotation.from_matrix(X[:3, :3]).as_rotvec(), X[:3, 3], Rotation.from_matrix(Y[:3, :3]).as_rotvec(), Y[:3, 3]]
    )
    sol = least_squares(residual, p0, method="lm", xtol=1e-12, ftol=1e-12)
    return unpack(sol.x)


def hand_eye(
    base_T_hand: ArrayLike,
    cam_T_target: ArrayLike,
    eye_to_hand: bool = False,
    threshold_mm: float = 5.0,
    threshold_deg: float = 1.5,
    iterations: int = 300,
    refine: bool = True,
    seed: int = 0,
    rotation_weight: float = 10.0,
) -> HandEyeResult:
    """Solve ``X`` from N poses (N >= 3): ``base_T_hand`` (N, 4, 4) and ``cam_T_target`` (N, 4, 4).

    ``threshold_mm`` and ``threshold_deg`` scale the residuals of ``A X = X B``; the inlier bound is
    the larger of them and three robust standard deviations of the best model's residuals, so noisy
    data keep their poses and gross outliers go. A pose is kept when most of its motions are inliers.
    """
    hand = check_transform(base_T_hand, tol=1e-4, name="robot poses")
    cam = check_transform(cam_T_target, tol=1e-4, name="camera-to-target poses")
    if hand.ndim != 3 or cam.shape != hand.shape:
        raise CalibrationError(f"need as many robot as target poses, got {hand.shape[0]} and {cam.shape[0]}")
    n = hand.shape[0]
    if n < 3:
        raise CalibrationError(f"hand-eye calibration needs at least 3 poses, got {n}")
    if eye_to_hand:
        hand = invert(hand)  # hand_T_base: the camera is then "on" the moving base
    motions = _motions(n)

    # each motion's rows of the linear system, made once: RANSAC's samples share their motions
    rows: dict[tuple[int, int], Array] = {}

    def motion_rows(a: int, b: int) -> Array:
        if (a, b) not in rows:
            rows[(a, b)] = _motion_rows(invert(hand[a]) @ hand[b], cam[a] @ invert(cam[b]))
        return rows[(a, b)]

    def fit(pairs: Sequence[tuple[int, int]]) -> Array:
        return _solve_rows(np.vstack([motion_rows(a, b) for a, b in pairs]))

    def pose_residuals(X: Array, ref: Sequence[int]) -> Array:
        """How far each pose's chain base_T_hand X cam_T_target is from the reference poses' mean."""
        chain = hand @ X @ cam
        Y = average_transforms(chain[list(ref)])
        mm = np.linalg.norm(chain[:, :3, 3] - Y[:3, 3], axis=1) * 1e3
        deg = np.degrees(np.asarray(rotation_angle_between(chain, Y)))
        return np.hypot(mm / threshold_mm, deg / threshold_deg)  # 1.0 = at both thresholds

    # LMedS-style RANSAC over poses (an outlier pose spoils every motion it is part of): keep the
    # sample of 3 poses whose model has the smallest median pose residual (robust to up to half the
    # poses being wrong), then set the inlier bound from that model's own noise, never tighter than
    # the given thresholds.
    rng = np.random.default_rng(seed)
    best_med, best_r = np.inf, None
    tried: set[tuple[int, ...]] = set()
    for _ in range(iterations):
        sample = sorted(rng.choice(n, size=3, replace=False).tolist())
        if tuple(sample) in tried:  # the same model again: it cannot beat itself
            continue
        tried.add(tuple(sample))
        try:
            X = fit(list(itertools.combinations(sample, 2)))
        except (CalibrationError, np.linalg.LinAlgError, ValueError):
            continue
        r = pose_residuals(X, sample)
        med = float(np.median(r))
        if med < best_med:
            best_med, best_r = med, r
    if best_r is None:
        raise CalibrationError("hand-eye calibration failed on every sample of poses (degenerate motions?)")
    # ... but never beyond what a calibration can leave (an absolute ceiling from the physics: when
    # every pose is hundreds of millimetres off, consensus among them is no calibration)
    from dvstear.calibration.plausibility import LIMITS

    ceiling = LIMITS["hand_eye_rms_mm"] / threshold_mm
    bound = min(max(1.0, 3.0 * 1.4826 * best_med), max(1.0, ceiling))
    poses = [i for i in range(n) if best_r[i] < bound]
    if len(poses) < 3:
        raise CalibrationError(
            f"fewer than 3 poses agree within {threshold_mm} mm / {threshold_deg} deg; check the data"
        )
    pairs = list(itertools.combinations(poses, 2)) if len(poses) <= 60 else list(itertools.pairwise(poses))
    check_motion_axes(hand, pairs)
    X = fit(pairs)
    if refine:
        X, Y = _refine(X, hand[poses], cam[poses], threshold_mm / 5.0, threshold_deg / 5.0 / rotation_weight)
    else:
        Y = average_transforms(np.stack([hand[i] @ X @ cam[i] for i in poses]))
    mm, deg = motion_errors(X, hand, cam, motions)
    inlier_motions = [k for k, (i, j) in enumerate(motions) if i in poses and j in poses]
    return HandEyeResult(X, Y, poses, motions, inlier_motions, mm, deg, eye_to_hand)


def heldout_motions(n: int) -> list[tuple[int, int]]:
    """The held-out motions of ``n`` held-out poses: each to the next, and the first to the last.

    The one definition of the held-out hand-eye error: the paper's Table III tests 10 motions;
    the CLI, the twin's calibration, the evaluation and the UI all use this.
    """
    if n < 2:
        return []
    return [(i, i + 1) for i in range(n - 1)] + ([(0, n - 1)] if n > 2 else [])


@dataclass(frozen=True)
class HandEyeFit:
    """A hand-eye fit and its error on poses it did not see (mm and degrees per held-out motion)."""

    result: HandEyeResult
    heldout_mm: Array
    heldout_deg: Array
    fit_poses: int

    @property
    def hand_T_cam(self) -> Array:
        return self.result.hand_T_cam

    def errors(self) -> dict[str, float | int]:
        """What a rig's ``hand_eye.yaml`` stores about this fit."""
        doc: dict[str, float | int] = {
            "fit_poses": self.fit_poses,
            "inliers": len(self.result.inlier_poses),
            "fit_rms_mm": self.result.rms_mm,
            "fit_rms_deg": self.result.rms_deg,
        }
        if self.heldout_mm.size:
            doc.update(
                {
                    "heldout_motions": int(self.heldout_mm.size),
                    "heldout_mm": float(self.heldout_mm.mean()),
                    "heldout_deg": float(self.heldout_deg.mean()),
                }
            )
        return doc


def fit_hand_eye(
    fit_base_T_hand: ArrayLike,
    fit_cam_T_target: ArrayLike,
    test_base_T_hand: ArrayLike | None = None,
    test_cam_T_target: ArrayLike | None = None,
    **options: float,
) -> HandEyeFit:
    """Hand-eye from the fit poses, its error on the held-out poses (:func:`heldout_motions`).

    ``options`` go to :func:`hand_eye` (thresholds, iterations...).
    """
    result = hand_eye(fit_base_T_hand, fit_cam_T_target, **options)  # type: ignore[arg-type]
    n_fit = len(np.asarray(fit_base_T_hand))
    if test_base_T_hand is None or test_cam_T_target is None or len(np.asarray(test_base_T_hand)) < 2:
        return HandEyeFit(result, np.zeros(0), np.zeros(0), n_fit)
    th = check_transform(test_base_T_hand, tol=1e-4, name="held-out robot poses")
    tc = check_transform(test_cam_T_target, tol=1e-4, name="held-out camera-to-target poses")
    if result.eye_to_hand:
        th = invert(th)
    mm, deg = motion_errors(result.hand_T_cam, th, tc, heldout_motions(len(th)))
    return HandEyeFit(result, mm, deg, n_fit)
