"""A PSM's pose-dependent kinematic correction: the joints it really has, and its shaft's sag.

A dVRK's reported kinematics go wrong in joint space first (potentiometer offsets, scale errors of
the outer yaw, pitch and insertion, the shaft bending under its own weight): Barragan et al. (2024)
bring their simulated dVRK from 5.0 to 1.3 mm of the real one with joint-space corrections alone,
and the dVRK's own depth calibration is an insertion offset. This model is that, the least a
kinematic calibration estimates:

    q_true[:3] = centre + (q_reported[:3] - offset - centre) / (1 + scale)      (yaw, pitch, insertion)
    rcm_T_tool = sag(fk(q_true), k), moved by d in its own frame                 (cantilever; control point)

``d`` is where the instrument's control point really is against its tool file (wear, tolerances,
a shaft that is not straight): with touches at several orientations it is seen, at one it is not.

Backlash: the outer yaw and pitch are cable and capstan drives, and the motors' encoders lead the
links by half the dead band in the direction of the last motion. The play operator run on the
reported joints (:class:`BacklashTracker`, with the fitted half-widths) gives that lead, which the
correction subtracts:

    q_true[:2] -= lead(history of q_reported[:2], backlash)

``centre`` is where a scale error does nothing (the outer joints at 0, 12 cm of insertion, the
middle of the workspace; any other centre is the same model with another offset). The rigid rest
(setup joints, hand-eye) stays in the paper's ``T_cor``. What it cannot represent (the links' lag,
the wrist's errors, the pivot's wobble, a bent shaft) is what it leaves.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.geometry.transforms import invert
from dvstear.kinematics.arms import PSMKinematics
from dvstear.kinematics.compliance import sagged_pose

Array = NDArray[np.float64]

__all__ = ["CENTRE", "GRAVITY_CART", "BacklashTracker", "JointCorrection", "play_operator"]

#: where the scale errors vanish: outer yaw (rad), outer pitch (rad), insertion (m)
CENTRE = np.array([0.0, 0.0, 0.12])
#: gravity in the patient cart's frame (its base stands level)
GRAVITY_CART = np.array([0.0, 0.0, -1.0])


def play_operator(x: ArrayLike, half_width: ArrayLike) -> Array:
    """Backlash: the lead of the driving side over ``x`` (N, J) for dead bands of ``half_width`` (J,).

    The classic play (hysteresis) operator: the follower stays put until the driver has crossed
    the dead band, so the lead is +half_width while moving up, -half_width while moving down, and
    keeps its last value while still. A sequential recurrence: no vectorised library routine
    computes it.
    """
    xs = np.asarray(x, dtype=np.float64)
    out = np.zeros_like(xs)
    b = np.broadcast_to(np.asarray(half_width, dtype=np.float64), xs.shape[1:])
    if xs.shape[0] == 0 or not np.any(b > 0):
        return out
    follower = xs[0].copy()
    for k in range(xs.shape[0]):
        follower = np.clip(follower, xs[k] - b, xs[k] + b)
        out[k] = xs[k] - follower
    return out


class BacklashTracker:
    """The play operator run on a PSM's reported outer yaw and pitch, sample by sample in time order.

    The reported joints lead the links by the backlash in the direction of the last motion; fed
    the reported joints, it returns that lead (the follower of the reported signal is the link).
    """

    def __init__(self, backlash: ArrayLike) -> None:
        self.backlash = np.abs(np.asarray(backlash, dtype=np.float64).reshape(2))
        self.follower: Array | None = None

    def update(self, q_reported: ArrayLike) -> Array:
        q = np.asarray(q_reported, dtype=np.float64)[:2]
        self.follower = (
            q.copy() if self.follower is None else np.clip(self.follower, q - self.backlash, q + self.backlash)
        )
        return q - self.follower


@dataclass(frozen=True)
class JointCorrection:
    """Offsets (rad, rad, m) and scales of yaw, pitch and insertion, the sag ``k`` (1/m) and the
    control point's offset ``tip_offset`` (m, tool frame)."""

    kinematics: PSMKinematics
    offset: Array
    scale: Array
    sag_per_m: float
    tip_offset: Array = field(default_factory=lambda: np.zeros(3))
    #: half the dead band of the outer yaw and pitch (rad)
    backlash: Array = field(default_factory=lambda: np.zeros(2))

    #: parameters in :meth:`vector` order
    SIZE = 12

    @staticmethod
    def identity(kinematics: PSMKinematics) -> JointCorrection:
        return JointCorrection(kinematics, np.zeros(3), np.zeros(3), 0.0, np.zeros(3), np.zeros(2))

    @staticmethod
    def from_vector(kinematics: PSMKinematics, x: ArrayLike) -> JointCorrection:
        v = np.asarray(x, dtype=np.float64)
        return JointCorrection(kinematics, v[:3].copy(), v[3:6].copy(), float(v[6]), v[7:10].copy(), v[10:12].copy())

    def vector(self) -> Array:
        return np.r_[self.offset, self.scale, self.sag_per_m, self.tip_offset, self.backlash]

    def tracker(self) -> BacklashTracker:
        return BacklashTracker(self.backlash)

    def leads(self, q_reported_stream: ArrayLike) -> Array:
        """(N, 2) backlash leads along a reported joint stream (N, >=2) in time order."""
        q = np.asarray(q_reported_stream, dtype=np.float64)
        return play_operator(q[:, :2], np.abs(self.backlash))

    def true_joints(self, q_reported: ArrayLike, lead: ArrayLike | None = None) -> Array:
        q = np.array(q_reported, dtype=np.float64)
        if lead is not None:
            q[:2] -= np.asarray(lead, dtype=np.float64)[:2]
        q[:3] = CENTRE + (q[:3] - self.offset - CENTRE) / (1.0 + self.scale)
        return q

    def ecm_T_psm(
        self, ecm_T_psm: ArrayLike, q_reported: ArrayLike, cart_T_ecm: ArrayLike, lead: ArrayLike | None = None
    ) -> Array:
        """The corrected tool pose in the ECM frame from the console's ``measured_cp`` and ``measured_js``.

        The console's pose is ``ecm_T_rcm @ fk(q)``; the RCM pose is kept and the arm's part redone
        with the corrected joints and the sag (gravity from the reported ``cart_T_ecm``).
        ``lead``: the backlash lead of this sample (:class:`BacklashTracker` with :attr:`backlash`;
        None: no backlash term).
        """
        T = np.asarray(ecm_T_psm, dtype=np.float64)
        q = np.asarray(q_reported, dtype=np.float64)
        kin = self.kinematics
        ecm_T_rcm = T @ invert(kin.fk(q))
        g_ecm = np.asarray(cart_T_ecm, dtype=np.float64)[:3, :3].T @ GRAVITY_CART
        g_rcm = ecm_T_rcm[:3, :3].T @ g_ecm
        rcm_T_tool, _ = sagged_pose(kin, self.true_joints(q, lead), g_rcm, self.sag_per_m)
        if self.tip_offset.any():
            rcm_T_tool = rcm_T_tool.copy()
            rcm_T_tool[:3, 3] += rcm_T_tool[:3, :3] @ self.tip_offset
        return ecm_T_rcm @ rcm_T_tool

    def ecm_T_psm_many(
        self, ecm_T_psm: ArrayLike, q_reported: ArrayLike, cart_T_ecm: ArrayLike, lead: ArrayLike | None = None
    ) -> Array:
        """:meth:`ecm_T_psm` over stacks (N, 4, 4), (N, 6), (N, 4, 4) or one ``cart_T_ecm``, (N, 2)."""
        T = np.asarray(ecm_T_psm, dtype=np.float64).reshape(-1, 4, 4)
        Q = np.asarray(q_reported, dtype=np.float64).reshape(len(T), -1)
        C = np.asarray(cart_T_ecm, dtype=np.float64)
        C = np.broadcast_to(C, (len(T), 4, 4)) if C.ndim == 2 else C
        D = None if lead is None else np.asarray(lead, dtype=np.float64).reshape(len(T), 2)
        return np.stack([self.ecm_T_psm(T[i], Q[i], C[i], None if D is None else D[i]) for i in range(len(T))])

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": "joint offsets and scales (yaw, pitch, insertion), shaft sag, control point offset",
            "offset": [float(v) for v in self.offset],
            "scale": [float(v) for v in self.scale],
            "sag_per_m": float(self.sag_per_m),
            "tip_offset": [float(v) for v in self.tip_offset],
            "backlash": [float(v) for v in self.backlash],
            "centre": [float(v) for v in CENTRE],
        }

    @staticmethod
    def from_dict(kinematics: PSMKinematics, data: dict[str, Any]) -> JointCorrection:
        try:
            out = JointCorrection(
                kinematics,
                np.asarray(data["offset"], dtype=np.float64).reshape(3),
                np.asarray(data["scale"], dtype=np.float64).reshape(3),
                float(data["sag_per_m"]),
                np.asarray(data.get("tip_offset", [0.0, 0.0, 0.0]), dtype=np.float64).reshape(3),
                np.asarray(data.get("backlash", [0.0, 0.0]), dtype=np.float64).reshape(2),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed joint correction ({exc})") from exc
        if (
            not np.isfinite(out.vector()).all()
            or np.any(np.abs(out.scale) > 0.5)
            or np.abs(out.tip_offset).max() > 0.02
            or np.abs(out.backlash).max() > 0.05
        ):
            raise ValueError(f"joint correction out of range: {out.to_dict()}")
        return out
