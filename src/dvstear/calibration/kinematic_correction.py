"""Kinematic corrections from fiducial touches: the paper's rigid ``c_T_ck`` and a pose-dependent one.

Both are fitted from the same touches (the jaw tip held on known fiducials of the registered task,
paper s. II-D). The **rigid** correction is the paper's: ``c_T_ck`` (its ``T_cor``) by Kabsch/Umeyama over
the touches, mistouches set aside (:mod:`dvstear.calibration.api_correction`). The **pose** correction adds a
:class:`~dvstear.kinematics.correction.JointCorrection` (offsets and scales of the outer yaw, pitch
and insertion, the shaft's sag, the control point, the backlash of the outer and wrist joints,
the pivot's wobble) and fits it together with ``c_T_ck``, by regularised least squares (scipy's
``least_squares``; the priors are the magnitudes a dVRK lab meets, so that 8 to 16 touches do not
have to pin 26 parameters alone). The touches turn the instrument's roll over +-150 deg
(:func:`~dvstear.kinematics.correction.touch_rolls`): what turns with the roll is seen.

    p_c = c_T_ck @ inv(ecm_T_c) @ J(ecm_T_psm, q, cart_T_ecm) @ tip     =   c_T_s @ p_s

A correction holds for the ECM pose it was fitted at: it is stored with that pose (the reported
``cart_T_ecm``) and the hand-eye it used, and :func:`dvstear.chain.carry_c_T_ck` moves it to the
ECM pose of a later registration.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dvstear.calibration import plausibility
from dvstear.calibration.api_correction import ApiCorrectionResult, api_correction_from_touches, kabsch_umeyama
from dvstear.calibration.correction_model import CORRECTION_MODELS, CorrectionModel
from dvstear.calibration.intrinsics import CalibrationError
from dvstear.calibration.rig import MissingCorrectionError, Rig, RigError
from dvstear.chain import carry_c_T_ck, p_c_actual, p_ck_reported
from dvstear.geometry.transforms import rotation_angle_between, transform_points
from dvstear.kinematics.arms import PSMKinematics
from dvstear.kinematics.correction import JointCorrection

Array = NDArray[np.float64]

log = logging.getLogger(__name__)

__all__ = [
    "API_TOUCHES",
    "CORRECTION_MODELS",
    "JOINT_FITS",
    "PARAM_BOUNDS",
    "CorrectionFit",
    "CorrectionModel",
    "PoseCorrectionResult",
    "Touches",
    "chosen_model",
    "fit_corrections",
    "fit_pose_correction",
    "guard_pose_correction",
    "parameter_flags",
    "rig_corrections_at",
    "save_corrections",
    "spread_order",
    "touches_to_fit",
]

#: a hand-eye further than this from the one a correction was fitted with (hand-eye calibrated
#: again after the touches) is said: the correction measured the robot through the old one
HAND_EYE_CHANGED_MM = 0.5
HAND_EYE_CHANGED_DEG = 0.25
_SAID: set[tuple[str, str, str, float, float]] = set()

#: prior standard deviations of the joint correction: offsets (yaw rad, pitch rad, insertion m),
#: scales, sag (1/m), control point (m), backlash of the outer and of the wrist joints (rad), the
#: pivot's wobble (m/rad). The dVRK docs: insertion offsets "often 5-10 mm", joint offsets of about
#: a degree; scales of a few percent; a sag of about 1 mm at 15 cm of shaft; a control point within
#: a millimetre or two of the tool file's; backlash of half a degree (capstans) and 1.5 degrees
#: (the wrist's cables: the first-pass potentiometer corrections, up to 1.5 deg); a pivot that
#: moves a few millimetres over a radian of the outer joints (unverified: no dVRK figure).
PRIOR_STD = np.concatenate(
    [
        np.deg2rad([1.0, 1.0]),
        [0.008, 0.05, 0.05, 0.05, 0.1, 0.0015, 0.0015, 0.0015],
        np.deg2rad([0.5, 0.5, 1.5, 1.5]),
        [0.003] * 6,
    ]
)
#: the parameters of the joint correction (:meth:`JointCorrection.vector` order), named for messages
PARAM_NAMES = (
    "yaw offset (rad)",
    "pitch offset (rad)",
    "insertion offset (m)",
    "yaw scale",
    "pitch scale",
    "insertion scale",
    "sag (1/m)",
    "control point x (m)",
    "control point y (m)",
    "control point z (m)",
    "yaw backlash (rad)",
    "pitch backlash (rad)",
    "wrist pitch backlash (rad)",
    "wrist yaw backlash (rad)",
    *(f"pivot wobble {a}/{j} (m/rad)" for a in "xyz" for j in ("yaw", "pitch")),
)
#: what the mechanism allows each parameter (lower, upper): beyond these no dVRK is, so a fit that
#: wants more is absorbing an error the model does not describe. Offsets: the potentiometer-encoder
#: consistency trips of a Classic PSM (5 deg, 5 mm; ``dvrk-errors.md``) and an insertion
#: offset's "often 5-10 mm" uncalibrated (15 mm); scales 10 %; a shaft sags down, never up (0 to
#: 0.3/m: 7 mm at 15 cm of shaft, far beyond a steel tube's own weight); the control point within
#: 4 mm of its tool file; backlash half-widths up to 1.5 deg (capstans) and 4 deg (wrist cables);
#: the pivot within 10 mm per radian.
PARAM_BOUNDS = np.array(
    [
        *([(-np.deg2rad(5.0), np.deg2rad(5.0))] * 2),
        (-0.015, 0.015),
        *([(-0.1, 0.1)] * 3),
        (0.0, 0.3),
        *([(-0.004, 0.004)] * 3),
        *([(0.0, np.deg2rad(1.5))] * 2),
        *([(0.0, np.deg2rad(4.0))] * 2),
        *([(-0.01, 0.01)] * 6),
    ]
)
#: a fitted parameter more than this many prior standard deviations from zero is said
PRIOR_SIGMAS = 3.0

#: how many fiducials a PSM touches for its API correction (all of them where a task has fewer): the
#: paper's 8 to fit and 8 to hold out (Table IV), then 8 more that the rig's correction is also
#: fitted on. Measured on the twin (5 robots, the recording's first 12 s, PSM1): 1.49 and 1.82 mm
#: of recorded tip error with two sets of 16 touches, 1.19 mm with 24 (the rigid correction: 4.1 mm).
API_TOUCHES = 24


def touches_to_fit(touches: int) -> int:
    """Of ``touches`` fiducials touched, how many the rigid correction is fitted on (the rest held
    out): half, the paper's 8 at most, 3 at least."""
    return max(3, min(8, touches // 2))


#: what one touch is worth: the operator's touch error and the registration's (m)
TOUCH_STD_M = 0.0006


@dataclass(frozen=True)
class Touches:
    """Accepted touches of one PSM: fiducials in the task frame and what the console reported."""

    p_s: Array  # (N, 3)
    ecm_T_psm: Array  # (N, 4, 4) measured_cp
    joints: Array  # (N, 6) measured_js
    cart_T_ecm: Array  # (N, 4, 4) /ECM/measured_cp at each touch
    #: (M, 6) the reported joints of the arm over the whole collection, in order (backlash), and
    #: (N,) where each touch is in it; None: no history, no backlash term
    joint_stream: Array | None = None
    stream_index: NDArray[np.int64] | None = None

    def __post_init__(self) -> None:
        n = len(self.p_s)
        if not (self.ecm_T_psm.shape == (n, 4, 4) and self.joints.shape[0] == n and self.cart_T_ecm.shape == (n, 4, 4)):
            raise CalibrationError("touches: positions, poses, joints and ECM poses do not match in number")
        for name in ("p_s", "ecm_T_psm", "joints", "cart_T_ecm"):
            if not np.isfinite(getattr(self, name)).all():
                raise CalibrationError(f"touches: {name} holds NaN or infinite values")

    def __len__(self) -> int:
        return len(self.p_s)


@dataclass(frozen=True)
class PoseCorrectionResult:
    """The pose-dependent correction of one camera: ``c_T_ck`` with the joint correction (mm errors)."""

    c_T_ck: Array
    joint: JointCorrection
    fit_residual_mm: Array
    heldout_residual_mm: Array
    uncorrected_heldout_mm: Array
    #: what is unphysical about the fit: a parameter on the mechanism's bound or far outside its
    #: prior (:func:`parameter_flags`); empty when none is
    flags: tuple[str, ...] = ()

    @property
    def heldout_mean_mm(self) -> float:
        return float(np.mean(self.heldout_residual_mm)) if self.heldout_residual_mm.size else float("nan")


def parameter_flags(x: ArrayLike) -> tuple[str, ...]:
    """Each fitted joint-correction parameter (:data:`PARAM_NAMES` order) that sits on the
    mechanism's bound (:data:`PARAM_BOUNDS`; a lower bound of zero is no flag: no sag, no backlash)
    or more than :data:`PRIOR_SIGMAS` prior standard deviations out: terms absorbing what the model
    does not describe."""
    v = np.asarray(x, dtype=np.float64).ravel()
    out = []
    for i, name in enumerate(PARAM_NAMES):
        lo, hi = PARAM_BOUNDS[i]
        tol = 1e-3 * (hi - lo)
        if v[i] >= hi - tol or (lo != 0.0 and v[i] <= lo + tol):
            out.append(f"{name} {v[i]:.4g} on the mechanism's bound [{lo:.4g}, {hi:.4g}]")
        elif abs(v[i]) > PRIOR_SIGMAS * PRIOR_STD[i]:
            out.append(f"{name} {v[i]:.4g}, {abs(v[i]) / PRIOR_STD[i]:.1f} prior deviations out")
    return tuple(out)


def _apply(T: Array, p: Array) -> Array:
    return transform_points(T, p)


def spread_order(fiducials: Mapping[str, ArrayLike]) -> list[str]:
    """Fiducial names in farthest-point order: any first k of them span the task as widely as k can
    (the fit touches first, the held-out ones after, both over the whole workspace)."""
    names = list(fiducials)
    if not names:
        return []
    pts = np.array([np.asarray(fiducials[n], dtype=np.float64) for n in names])
    centre = pts.mean(axis=0)
    order = [int(np.argmax(np.linalg.norm(pts - centre, axis=1)))]
    dist = np.linalg.norm(pts - pts[order[0]], axis=1)
    while len(order) < len(names):
        k = int(np.argmax(dist))
        order.append(k)
        dist = np.minimum(dist, np.linalg.norm(pts - pts[k], axis=1))
    return [names[i] for i in order]


def fit_pose_correction(
    ecm_T_c: ArrayLike,
    c_T_s: ArrayLike,
    touches: Touches,
    tip_psm: ArrayLike,
    kinematics: PSMKinematics,
    fit: Sequence[int] | None = None,
    test: Sequence[int] | None = None,
    start_c_T_ck: ArrayLike | None = None,
) -> PoseCorrectionResult:
    """Fit ``c_T_ck`` and the joint correction on the ``fit`` touches; residuals on ``test``.

    26 parameters (6 of ``c_T_ck``, 20 of the joint correction) with their priors: a few touches
    give the prior back where they say nothing (a control point seen from one orientation only).
    """
    ecm_T_c = np.asarray(ecm_T_c, dtype=np.float64)
    tip = np.asarray(tip_psm, dtype=np.float64).reshape(3)
    act = p_c_actual(c_T_s, touches.p_s)
    fit_idx = np.arange(len(touches)) if fit is None else np.asarray(list(fit), dtype=int)
    test_idx = np.zeros(0, dtype=int) if test is None else np.asarray(list(test), dtype=int)
    if fit_idx.size < 4:
        raise CalibrationError(f"the pose correction needs at least 4 touches to fit, got {fit_idx.size}")

    # the joints' history for the backlash, thinned to 10 Hz (smooth hand motion; every touch kept)
    sub_stream = sub_index = None
    if touches.joint_stream is not None and touches.stream_index is not None:
        keep = np.union1d(np.arange(0, len(touches.joint_stream), 25), touches.stream_index)
        sub_stream = touches.joint_stream[keep]
        sub_index = np.searchsorted(keep, touches.stream_index)

    # what no parameter changes, once: each touch's RCM in the ECM frame and gravity there
    kept_T, kept_g = JointCorrection.identity(kinematics).reported_rcm(
        touches.ecm_T_psm, touches.joints, touches.cart_T_ecm
    )
    lead_cache: dict[tuple[float, ...], Array] = {}  # the play operator's leads per set of dead bands

    def predicted(x: Array, idx: NDArray[np.int64]) -> Array:
        return _apply(t_cor(x), reported_ck(x, idx))

    def reported_ck(x: Array, idx: NDArray[np.int64]) -> Array:
        """The touches' tips in the camera frame by the corrected kinematics (before ``c_T_ck``)."""
        joint = JointCorrection.from_vector(kinematics, x[6:])
        leads = None
        if sub_stream is not None and sub_index is not None:
            key = tuple(joint.half_widths)
            if key not in lead_cache:
                lead_cache.clear()  # (the optimiser moves on: only the latest is worth keeping)
                lead_cache[key] = joint.leads(sub_stream)[sub_index]
            leads = lead_cache[key]
        poses = kept_T[idx] @ joint.rcm_T_tool_many(
            touches.joints[idx], kept_g[idx], None if leads is None else leads[idx]
        )
        return p_ck_reported(ecm_T_c, poses, tip).reshape(-1, 3)

    # the fit touches' tips for the latest joint correction: the finite differences of the six
    # c_T_ck parameters leave it unchanged (6 of every 27 evaluations reuse it)
    fit_ck: dict[bytes, Array] = {}

    def residual(x: Array) -> Array:
        key = x[6:].tobytes()
        if key not in fit_ck:
            fit_ck.clear()
            fit_ck[key] = reported_ck(x, fit_idx)
        data = (_apply(t_cor(x), fit_ck[key]) - act[fit_idx]).ravel() / TOUCH_STD_M
        return np.r_[data, x[6:] / PRIOR_STD]

    rep = p_ck_reported(ecm_T_c, touches.ecm_T_psm, tip).reshape(-1, 3)
    T0 = (
        np.asarray(start_c_T_ck, dtype=np.float64)
        if start_c_T_ck is not None
        else kabsch_umeyama(rep[fit_idx], act[fit_idx])
    )
    # c_T_ck is solved for as a small motion of the start, applied about the touches' centroid
    # (``c_T_ck = T0 @ exp(x[:6])`` there): its parameters start at exactly zero. Solved for as
    # c_T_ck itself, a start at the identity (a registration made from the touches themselves) left
    # scipy's first trust region at the start's scaled size, about 1e-13, and the fit stopped after
    # 2 evaluations with the rigid result.
    centre = rep[fit_idx].mean(axis=0)

    def t_cor(x: Array) -> Array:
        D = np.eye(4)
        D[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
        D[:3, 3] = centre + x[3:6] - D[:3, :3] @ centre
        return T0 @ D

    # (the parameters bounded below by zero, the sag and the dead bands, start a tenth of a prior
    # deviation inside: scipy's trust region starts at the scaled start's size, and one at the bound
    # is moved in by only 1e-10)
    x0 = np.r_[np.zeros(6), np.where(PARAM_BOUNDS[:, 0] == 0.0, 0.1 * PRIOR_STD, 0.0)]
    # The dead bands make the cost kinked in their half-widths (the play operator's leads are
    # piecewise in them), so at the minimum scipy's default tolerances (1e-8) are never met and the
    # solver crawls to its 2600 evaluations: measured on one PSM's 8 touches, 27 evaluations reached
    # a cost within 1e-4 of where 2600 (92 s) got, the held-out error the same to 0.0001 mm.
    sol = least_squares(
        residual,
        x0,
        bounds=(np.r_[[-np.inf] * 6, PARAM_BOUNDS[:, 0]], np.r_[[np.inf] * 6, PARAM_BOUNDS[:, 1]]),
        x_scale=np.r_[[0.01] * 3, [0.001] * 3, PRIOR_STD],
        method="trf",
        ftol=1e-6,
        xtol=1e-6,
        max_nfev=400,
    )
    x = sol.x
    c_T_ck = t_cor(x)
    joint = JointCorrection.from_vector(kinematics, x[6:])
    fit_res = np.linalg.norm(predicted(x, fit_idx) - act[fit_idx], axis=1) * 1e3
    held = np.linalg.norm(predicted(x, test_idx) - act[test_idx], axis=1) * 1e3 if test_idx.size else np.zeros(0)
    raw = np.linalg.norm(rep[test_idx] - act[test_idx], axis=1) * 1e3
    flags = parameter_flags(x[6:])
    if flags:
        log.warning("the pose-dependent correction's fit is not physical: %s", "; ".join(flags))
    return PoseCorrectionResult(c_T_ck, joint, fit_res, held, raw, flags)


def guard_pose_correction(
    pose: PoseCorrectionResult, rigid_c_T_ck: ArrayLike, ecm_T_c: ArrayLike, touches: Touches
) -> PoseCorrectionResult:
    """``pose`` held where its touches were (:meth:`JointCorrection.guarded`): beyond the touched
    region it fades to the rigid correction ``rigid_c_T_ck`` of the same camera, expressed in the
    pose correction's RCM frame (``E`` below), so that far from the touches it gives the rigid
    correction's pose exactly::

        T_pose @ inv(ecm_T_c) @ ecm_T_rcm @ E @ fk(q)  =  T_rigid @ inv(ecm_T_c) @ ecm_T_rcm @ fk(q)
        E = inv(ecm_T_rcm) @ ecm_T_c @ inv(T_pose) @ T_rigid @ inv(ecm_T_c) @ ecm_T_rcm
    """
    from dvstear.geometry.transforms import invert

    kin = pose.joint.kinematics
    ecm_T_c = np.asarray(ecm_T_c, dtype=np.float64)
    ecm_T_rcm = touches.ecm_T_psm[0] @ invert(kin.fk(touches.joints[0]))
    E = (
        invert(ecm_T_rcm)
        @ ecm_T_c
        @ invert(pose.c_T_ck)
        @ np.asarray(rigid_c_T_ck, dtype=np.float64)
        @ invert(ecm_T_c)
        @ ecm_T_rcm
    )
    touched = kin.fk(touches.joints)[:, :3, 3]
    return replace(pose, joint=pose.joint.guarded(touched, E))


#: the fit of each joint-dependent model from the touches and the rigid fit of the same camera (its
#: start and what it falls back to away from the touches): the one table a new model is added to
JointFit = Callable[
    [
        Array,
        Array,
        "Touches",
        Array,
        PSMKinematics,
        "Sequence[int] | None",
        "Sequence[int] | None",
        ApiCorrectionResult,
    ],
    Any,
]


def _fit_pose(
    ecm_T_c: Array,
    c_T_s: Array,
    touches: Touches,
    tip_psm: Array,
    kinematics: PSMKinematics,
    fit: Sequence[int] | None,
    test: Sequence[int] | None,
    rigid: ApiCorrectionResult,
) -> PoseCorrectionResult:
    pose = fit_pose_correction(ecm_T_c, c_T_s, touches, tip_psm, kinematics, fit, test, rigid.c_T_ck)
    return guard_pose_correction(pose, rigid.c_T_ck, ecm_T_c, touches)


JOINT_FITS: dict[CorrectionModel, JointFit] = {CorrectionModel.POSE: _fit_pose}


@dataclass
class CorrectionFit:
    """Every model's correction of one PSM for both eyes, with where they were fitted.

    ``held[model][eye]``: fitted on the fit split, its errors on the held-out touches;
    ``kept[model][eye]``: fitted on every touch (what a rig keeps). Each result has ``c_T_ck``,
    ``fit_residual_mm``, ``heldout_mean_mm``; a joint-dependent model's has ``joint`` and ``flags``.
    """

    psm: str
    tool: str
    cart_T_ecm: Array  # the reported ECM pose of the touches (their mean; the ECM is still)
    ecm_T_c: dict[str, Array]  # eye -> the hand-eye used
    held: dict[CorrectionModel, dict[str, Any]] = field(default_factory=lambda: {m: {} for m in CorrectionModel})
    kept: dict[CorrectionModel, dict[str, Any]] = field(default_factory=lambda: {m: {} for m in CorrectionModel})

    @property
    def rigid(self) -> dict[str, ApiCorrectionResult]:
        return self.held[CorrectionModel.RIGID]

    @property
    def pose(self) -> dict[str, PoseCorrectionResult]:
        return self.held[CorrectionModel.POSE]

    @property
    def eyes(self) -> list[str]:
        return list(self.rigid)

    def heldout_mm(self, model: str, eye: str) -> float:
        """Mean held-out error of ``model`` for ``eye`` (NaN when nothing was held out)."""
        return float(self.held[CorrectionModel.parse(model)][eye].heldout_mean_mm)

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for eye in self.eyes:
            r = self.rigid[eye]
            out[eye] = {f"{m}_heldout_mm": self.heldout_mm(m, eye) for m in CorrectionModel}
            out[eye]["uncorrected_mm"] = (
                float(np.mean(r.uncorrected_heldout_mm)) if r.uncorrected_heldout_mm.size else None
            )
            out[eye].update({f"{m}_joint": self.held[m][eye].joint.to_dict() for m in JOINT_FITS})
        return out


def fit_corrections(
    psm: str,
    tool: str,
    touches: Touches,
    registrations: dict[str, Array],
    hand_eye: dict[str, Array],
    tip_psm: ArrayLike,
    kinematics: PSMKinematics,
    fit: Sequence[int] | None = None,
    test: Sequence[int] | None = None,
) -> CorrectionFit:
    """Every model for each eye (``registrations[eye]`` = ``c_T_s`` at the touches, ``hand_eye[eye]`` = ``ecm_T_c``).

    With a ``fit``/``test`` split, the held-out errors of each model are measured on ``test``, and
    each model is fitted again on every touch for the rig (:attr:`CorrectionFit.kept`).
    """
    motion = np.linalg.norm(touches.cart_T_ecm[:, :3, 3] - touches.cart_T_ecm[0, :3, 3], axis=1)
    if float(motion.max()) > 0.002:
        raise CalibrationError(
            f"the ECM moved by {motion.max() * 1e3:.1f} mm during the touches; keep the endoscope still "
            "from the registration to the last touch"
        )
    out = CorrectionFit(
        psm, tool, touches.cart_T_ecm[0].copy(), {e: np.asarray(ecm_T_c) for e, ecm_T_c in hand_eye.items()}
    )
    tip = np.asarray(tip_psm, dtype=np.float64)
    split = test is not None and len(list(test)) > 0
    for eye, c_T_s in registrations.items():
        ecm_T_c = hand_eye[eye]
        # the paper's rigid fit, in its one place; then each joint-dependent model from it
        rigid = api_correction_from_touches(ecm_T_c, c_T_s, touches.ecm_T_psm, touches.p_s, tip, fit, test)
        rigid_all = api_correction_from_touches(ecm_T_c, c_T_s, touches.ecm_T_psm, touches.p_s, tip) if split else rigid
        out.held[CorrectionModel.RIGID][eye], out.kept[CorrectionModel.RIGID][eye] = rigid, rigid_all
        for model, fit_model in JOINT_FITS.items():
            held = fit_model(ecm_T_c, c_T_s, touches, tip, kinematics, fit, test, rigid)
            kept = fit_model(ecm_T_c, c_T_s, touches, tip, kinematics, None, None, rigid_all) if split else held
            out.held[model][eye], out.kept[model][eye] = held, kept
    return out


def chosen_model(fit: CorrectionFit) -> CorrectionModel:
    """The model with the smallest mean held-out error over both eyes (a tie goes to the richer one);
    with nothing held out, the richest."""
    means = {m: [fit.heldout_mm(m, e) for e in fit.eyes] for m in CorrectionModel}
    richest = list(CorrectionModel)[-1]
    if not fit.eyes or not all(np.isfinite(v).all() for v in means.values()):
        return richest
    return min(reversed(list(CorrectionModel)), key=lambda m: float(np.mean(means[m])))


def save_corrections(rig: Rig, fit: CorrectionFit, source: str, accept_implausible: bool = False) -> CorrectionModel:
    """Write every model of ``fit`` (fitted on every touch) into the rig, with where they were
    fitted, and choose for recordings the one with the smaller held-out error (returned); an
    implausible correction is refused (:mod:`~dvstear.calibration.plausibility`) unless
    ``accept_implausible``."""
    model = chosen_model(fit)
    kept_rigid = fit.kept[CorrectionModel.RIGID]
    # both eyes judged before either is written: a refusal leaves the rig as it was
    for eye, r in kept_rigid.items():
        held = fit.rigid[eye].heldout_residual_mm if eye in fit.rigid else None
        plausibility.refuse(plausibility.rigid_correction(r.c_T_ck, r.fit_residual_mm, held), accept_implausible)
    for eye, r in kept_rigid.items():
        errors: dict[str, Any] = {
            "fit_rms_mm": float(np.sqrt(np.mean(np.square(r.fit_residual_mm)))) if r.fit_residual_mm.size else 0.0,
            "heldout_mm": fit.rigid[eye].heldout_mean_mm,
            "inliers": len(r.inliers),
        }
        for m in JOINT_FITS:
            errors[f"{m}_heldout_mm"] = fit.held[m][eye].heldout_mean_mm
            errors[f"{m}_flags"] = list(fit.kept[m][eye].flags)
        rig.save_api_correction(
            fit.psm,
            eye,
            r.c_T_ck,
            source,
            {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in errors.items()},
            cart_T_ecm=fit.cart_T_ecm,
            ecm_T_c=fit.ecm_T_c[eye],
            joint_models={
                str(m): {"c_T_ck": fit.kept[m][eye].c_T_ck, "joint": fit.kept[m][eye].joint.to_dict()}
                for m in JOINT_FITS
            },
            model=model,
            accept_implausible=accept_implausible,
        )
    return model


def rig_corrections_at(
    rig: Rig,
    psms: Sequence[str],
    tools: dict[str, str],
    cart_T_ecmi: ArrayLike,
    model: str | None = None,
) -> tuple[dict[str, Array], dict[str, Array], dict[str, JointCorrection], dict[str, str]]:
    """The rig's corrections for a registration with the ECM at ``cart_T_ecmi``.

    Returns (left ``c_T_ck`` per PSM, right ``c_T_ck`` per PSM, joint corrections per PSM, the model
    used per PSM). Each ``c_T_ck`` is carried from the ECM pose of its touches to ``cart_T_ecmi`` with the
    rig's hand-eye now. A PSM without a correction gets the identity and a warning; an older rig
    without the ECM pose of its touches is used as it is, with a warning that it holds only if the
    endoscope has not moved since.
    """
    from dvstear.kinematics.tools import psm_for_tool

    T_left: dict[str, Array] = {}
    T_right: dict[str, Array] = {}
    joints: dict[str, JointCorrection] = {}
    used: dict[str, str] = {}
    for psm in psms:
        chosen = model
        if chosen is None:
            try:
                chosen = rig.correction_model(psm)
            except RigError:
                chosen = CorrectionModel.RIGID
        used[psm] = chosen
        for eye, out in (("left", T_left), ("right", T_right)):
            try:
                corr = rig.correction(psm, eye, chosen)
            except RigError as exc:
                if model is not None and isinstance(exc, MissingCorrectionError):
                    raise  # the model asked for by name: not silently uncorrected
                log.warning("%s; recording %s uncorrected", exc, psm)
                out[psm] = np.eye(4)
                if eye == "left":
                    used[psm] = "none"  # what the recording says of it
                continue
            ecm_T_c_now = rig.ecm_T_c(eye)
            if corr.cart_T_ecm is None:
                log.warning(
                    "%s: the %s correction of %s does not say at which ECM pose it was fitted; it is right "
                    "only if the endoscope has not moved since the touches (refit to carry it over)",
                    rig.path,
                    eye,
                    psm,
                )
                out[psm] = corr.c_T_ck
            else:
                ecm_T_c_fit = corr.ecm_T_c if corr.ecm_T_c is not None else ecm_T_c_now
                moved_mm = float(np.linalg.norm(ecm_T_c_fit[:3, 3] - ecm_T_c_now[:3, 3]) * 1e3)
                turned_deg = float(np.degrees(rotation_angle_between(ecm_T_c_fit[:3, :3], ecm_T_c_now[:3, :3])))
                said = (str(rig.path), psm, eye, round(moved_mm, 1), round(turned_deg, 2))
                if (moved_mm > HAND_EYE_CHANGED_MM or turned_deg > HAND_EYE_CHANGED_DEG) and said not in _SAID:
                    _SAID.add(said)  # once per rig and change, not at every registration
                    log.warning(
                        "%s: the %s hand-eye is %.1f mm / %.2f deg from the one the %s API correction was "
                        "fitted with: the touches measured the robot through the old one, so the correction "
                        "carries its error; touch the fiducials again (dvstear calibrate collect api)",
                        rig.path,
                        eye,
                        moved_mm,
                        turned_deg,
                        psm,
                    )
                out[psm] = carry_c_T_ck(corr.c_T_ck, ecm_T_c_fit, corr.cart_T_ecm, cart_T_ecmi, ecm_T_c_now)
            if eye == "left" and corr.joint is not None:
                joints[psm] = JointCorrection.from_dict(psm_for_tool(tools[psm]), corr.joint)
    return T_left, T_right, joints, used
