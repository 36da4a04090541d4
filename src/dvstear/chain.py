"""The transform chains of the method, in one place (``shared/reference/system.md`` s1 and s3).

Recording (paper eq. 1), the tool in the task frame::

    ecmi_T_ecm = inv(cart_T_ecmi) @ cart_T_ecm
    s_T_psm    = inv(lci_T_s) @ c_T_ck @ inv(ecm_T_lc) @ ecmi_T_ecm @ ecm_T_psm

Playback (paper eq. 3), the task seen from each camera now::

    lc_T_s = inv(ecm_T_lc) @ inv(ecmi_T_ecm) @ ecm_T_lc @ lci_T_s

API correction (paper s. III-C), a point ``p_psm`` of the tool (its jaw tip) where the kinematics
put it in the camera frame, and where the registration says the touched fiducial ``p_s`` is::

    p_ck = inv(ecm_T_c) @ ecm_T_psm @ p_psm        (reported; ``ck``: the camera frame as the kinematics see it)
    p_c  = c_T_s @ p_s                             (actual)
    c_T_ck                                         (the paper's T_cor: fitted so that p_c = c_T_ck @ p_ck)

The correction holds at the ECM pose where it was fitted (``cart_T_ecmf``); at another (the
registration's, ``cart_T_ecmi``) it is the same correction seen from the moved camera
(:func:`carry_c_T_ck`)::

    cf_T_ci   = inv(ecm_T_c) @ inv(cart_T_ecmf) @ cart_T_ecmi @ ecm_T_c
    c_T_ck(i) = inv(cf_T_ci) @ c_T_ck(f) @ cf_T_ci

A pose-dependent correction first redoes the arm's part of ``ecm_T_psm`` from corrected joints
(:class:`~dvstear.kinematics.correction.JointCorrection`), then applies ``c_T_ck`` as above.

``i`` marks the moment of scene registration. Recording, playback, calibration, evaluation and the
UI all call these functions; nobody else multiplies these matrices.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.errors import DvstearError
from dvstear.geometry.transforms import check_transform, invert, transform_points

if TYPE_CHECKING:
    from dvstear.kinematics.correction import JointCorrection

Array = NDArray[np.float64]

__all__ = [
    "LiveChain",
    "TaskCalibration",
    "carry_c_T_ck",
    "ecmi_T_ecm",
    "eye_T_s",
    "p_c_actual",
    "p_ck_reported",
    "s_T_psm",
]


def ecmi_T_ecm(cart_T_ecmi: ArrayLike, cart_T_ecm: ArrayLike) -> Array:
    """Motion of the ECM tip since registration (works on stacks of ``cart_T_ecm``)."""
    return invert(np.asarray(cart_T_ecmi, dtype=np.float64)) @ np.asarray(cart_T_ecm, dtype=np.float64)


def s_T_psm(
    lci_T_s: ArrayLike, c_T_ck: ArrayLike, ecm_T_lc: ArrayLike, ecmi_T_ecm_: ArrayLike, ecm_T_psm: ArrayLike
) -> Array:
    """Paper eq. 1: the PSM tool frame in the task frame (stacks of the last two are fine)."""
    fixed = (
        invert(np.asarray(lci_T_s, dtype=np.float64))
        @ np.asarray(c_T_ck, dtype=np.float64)
        @ invert(np.asarray(ecm_T_lc, dtype=np.float64))
    )
    return fixed @ np.asarray(ecmi_T_ecm_, dtype=np.float64) @ np.asarray(ecm_T_psm, dtype=np.float64)


def eye_T_s(ecm_T_eye: ArrayLike, ecmi_T_ecm_: ArrayLike, eyei_T_s: ArrayLike) -> Array:
    """Paper eq. 3: ``lc_T_s`` (or ``rc_T_s``) now, from the registration and the ECM motion since."""
    ecm_T_c = np.asarray(ecm_T_eye, dtype=np.float64)
    return (
        invert(ecm_T_c)
        @ invert(np.asarray(ecmi_T_ecm_, dtype=np.float64))
        @ ecm_T_c
        @ np.asarray(eyei_T_s, dtype=np.float64)
    )


def carry_c_T_ck(
    c_T_ck: ArrayLike,
    ecm_T_c: ArrayLike,
    cart_T_ecmf: ArrayLike,
    cart_T_ecmi: ArrayLike,
    ecm_T_c_now: ArrayLike | None = None,
) -> Array:
    """An API correction fitted with the ECM at ``cart_T_ecmf`` (and hand-eye ``ecm_T_c``), for the
    camera with the ECM at ``cart_T_ecmi`` (and hand-eye ``ecm_T_c_now``, default the same).

    The robot's error lives in the cart (setup joints, arms), not in the camera, so the camera-frame
    ``c_T_ck`` turns with the camera: the correction in the cart frame,
    ``K = cart_T_ecmf @ ecm_T_c @ c_T_ck @ inv(ecm_T_c) @ inv(cart_T_ecmf)``, seen from the camera now.
    """
    ecm_T_cf = np.asarray(ecm_T_c, dtype=np.float64)  # the hand-eye the correction was fitted with
    ecm_T_ci = ecm_T_cf if ecm_T_c_now is None else np.asarray(ecm_T_c_now, dtype=np.float64)
    Ef, Ei = np.asarray(cart_T_ecmf, dtype=np.float64), np.asarray(cart_T_ecmi, dtype=np.float64)
    K = Ef @ ecm_T_cf @ np.asarray(c_T_ck, dtype=np.float64) @ invert(ecm_T_cf) @ invert(Ef)
    return invert(ecm_T_ci) @ invert(Ei) @ K @ Ei @ ecm_T_ci


def p_ck_reported(ecm_T_c: ArrayLike, ecm_T_psm: ArrayLike, p_psm: ArrayLike) -> Array:
    """Where the kinematics put the tool point ``p_psm`` (metres, tool frame) in the camera frame.

    ``ecm_T_psm`` may be a stack (N, 4, 4); returns (N, 3) (or (3,) for one pose).
    """
    T = invert(np.asarray(ecm_T_c, dtype=np.float64)) @ np.asarray(ecm_T_psm, dtype=np.float64)
    p = np.append(np.asarray(p_psm, dtype=np.float64).reshape(3), 1.0)
    return (T @ p)[..., :3]


def p_c_actual(c_T_s: ArrayLike, p_s: ArrayLike) -> Array:
    """Task points ``p_s`` (N, 3), metres, in the camera frame through the registration ``c_T_s``."""
    T = np.asarray(c_T_s, dtype=np.float64)
    return transform_points(T, np.asarray(p_s, dtype=np.float64))


@dataclass(frozen=True)
class TaskCalibration:
    """Everything constant in eq. 1 and eq. 3 for one session: registration, hand-eye, API correction.

    ``c_T_ck_left[psm]`` is that PSM's ``c_T_ck`` for the left camera (see the module docstring).
    """

    lci_T_s: Array
    rci_T_s: Array
    ecm_T_lc: Array
    ecm_T_rc: Array
    cart_T_ecmi: Array
    c_T_ck_left: dict[str, Array]  # per PSM
    #: per PSM with a pose-dependent correction: its joint correction (applied before ``c_T_ck``)
    joint: dict[str, JointCorrection] = field(default_factory=dict)
    #: per PSM, the name of its correction model (:class:`~dvstear.calibration.correction_model.CorrectionModel`;
    #: empty: ``pose`` where :attr:`joint` has the PSM, else ``rigid``), as recordings say it
    models: dict[str, str] = field(default_factory=dict)
    #: the rig's calibrations written although implausible (``--accept-implausible``): every
    #: recording made with this calibration says so (:func:`~dvstear.recording.recorder.recording_metadata`)
    accepted_implausible: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("lci_T_s", "rci_T_s", "ecm_T_lc", "ecm_T_rc", "cart_T_ecmi"):
            object.__setattr__(self, name, check_transform(getattr(self, name), tol=1e-5, name=name))
        object.__setattr__(
            self,
            "c_T_ck_left",
            {k: check_transform(v, tol=1e-5, name=f"c_T_ck {k}") for k, v in self.c_T_ck_left.items()},
        )

    def s_T_psm(
        self,
        psm: str,
        cart_T_ecm: ArrayLike,
        ecm_T_psm: ArrayLike,
        joints: ArrayLike | None = None,
        leads: ArrayLike | None = None,
    ) -> Array:
        """Eq. 1 for ``psm`` (the left camera's chain, as the paper records); stacks are fine.

        ``joints`` (``measured_js``, matching ``ecm_T_psm``) are needed when ``psm`` has a
        pose-dependent correction; ``leads`` (its backlash leads, from
        :meth:`~dvstear.kinematics.correction.JointCorrection.tracker`) for its backlash term.
        """
        c_T_ck = self.c_T_ck_left.get(psm, np.eye(4))
        pose = np.asarray(ecm_T_psm, dtype=np.float64)
        joint = self.joint.get(psm)
        if joint is not None:
            if joints is None:
                raise DvstearError(f"{psm} has a pose-dependent correction: its measured_js are needed")
            pose = (
                joint.ecm_T_psm(pose, joints, cart_T_ecm, leads)
                if pose.ndim == 2
                else joint.ecm_T_psm_many(pose, joints, cart_T_ecm, leads)
            )
        return s_T_psm(self.lci_T_s, c_T_ck, self.ecm_T_lc, ecmi_T_ecm(self.cart_T_ecmi, cart_T_ecm), pose)

    def s_T_rcm(self, psm: str, cart_T_ecm: ArrayLike, ecm_T_psm: ArrayLike, rcm_T_psm: ArrayLike) -> Array:
        """Where ``psm``'s remote centre of motion is in the task frame: eq. 1 for its base frame
        ``ecm_T_rcm = ecm_T_psm @ inv(rcm_T_psm)`` (``measured_cp`` and ``local/measured_cp`` of one
        sample). The rigid ``c_T_ck`` applies to the whole arm; a pose-dependent correction redoes the
        arm's joints and keeps the RCM (:meth:`JointCorrection.ecm_T_psm`), so it adds only its pivot's
        wobble with the outer joints, which this leaves out (a few millimetres per radian: about a
        millimetre over a task's range of yaw and pitch)."""
        ecm_T_rcm = np.asarray(ecm_T_psm, dtype=np.float64) @ invert(np.asarray(rcm_T_psm, dtype=np.float64))
        c_T_ck = self.c_T_ck_left.get(psm, np.eye(4))
        return s_T_psm(self.lci_T_s, c_T_ck, self.ecm_T_lc, ecmi_T_ecm(self.cart_T_ecmi, cart_T_ecm), ecm_T_rcm)

    def live(self) -> LiveChain:
        """Eq. 1 sample by sample on a live stream (keeps each PSM's backlash state)."""
        return LiveChain(self)

    def lc_T_s(self, cart_T_ecm: ArrayLike) -> Array:
        return eye_T_s(self.ecm_T_lc, ecmi_T_ecm(self.cart_T_ecmi, cart_T_ecm), self.lci_T_s)

    def rc_T_s(self, cart_T_ecm: ArrayLike) -> Array:
        return eye_T_s(self.ecm_T_rc, ecmi_T_ecm(self.cart_T_ecmi, cart_T_ecm), self.rci_T_s)


class LiveChain:
    """Eq. 1 on a live stream, one sample at a time, in time order: the pose-dependent correction's
    backlash term needs the history of each PSM's joints (:meth:`JointCorrection.tracker`)."""

    def __init__(self, calibration: TaskCalibration) -> None:
        self.calibration = calibration
        self._trackers: dict[str, Any] = {}

    def s_T_psm(
        self, psm: str, cart_T_ecm: ArrayLike, measured_cp: ArrayLike | None, joints: ArrayLike | None
    ) -> Array | None:
        """The tool in the task frame now; None without a pose (or, with a pose-dependent
        correction, without six finite joints)."""
        if measured_cp is None:
            return None
        cal = self.calibration
        if psm not in cal.joint:
            return cal.s_T_psm(psm, cart_T_ecm, measured_cp)
        lead = self.track(psm, joints)
        if lead is None:
            return None
        return cal.s_T_psm(psm, cart_T_ecm, measured_cp, np.asarray(joints, dtype=np.float64), lead)

    def track(self, psm: str, joints: ArrayLike | None) -> Array | None:
        """Only the backlash state of a sample not worth a pose (a caller that samples the stream
        more sparsely than it comes keeps the state right at the cost of a clip). Its lead; None
        without six finite joints (or a PSM without a pose-dependent correction)."""
        cal = self.calibration
        if psm not in cal.joint:
            return None
        q = None if joints is None else np.asarray(joints, dtype=np.float64)
        if q is None or q.size < 6 or not np.isfinite(q).all():
            return None
        tracker = self._trackers.get(psm)
        if tracker is None:
            tracker = self._trackers[psm] = cal.joint[psm].tracker()
        return np.asarray(tracker.update(q), dtype=np.float64)
