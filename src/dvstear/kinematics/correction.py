"""A PSM's pose-dependent kinematic correction: the joints it really has, and its shaft's sag.

A dVRK's reported kinematics go wrong in joint space first (potentiometer offsets, scale errors of
the outer yaw, pitch and insertion, the shaft bending under its own weight): Barragan et al. (2024)
bring their simulated dVRK from 5.0 to 1.3 mm of the real one with joint-space corrections alone,
and the dVRK's own depth calibration is an insertion offset. This model is that, the least a
kinematic calibration estimates:

    q_true[:3] = centre + (q_reported[:3] - offset - centre) / (1 + scale)      (yaw, pitch, insertion)
    rcm_T_tool = sag(fk(q_true), k)                                              (cantilever, gravity)

``centre`` is where a scale error does nothing (the outer joints at 0, 12 cm of insertion, the
middle of the workspace; any other centre is the same model with another offset). The rigid rest
(setup joints, hand-eye) stays in the paper's ``T_cor``. What it cannot represent (backlash, the
links' lag, the wrist's errors, a bent shaft) is what it leaves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.geometry.transforms import invert
from dvstear.kinematics.arms import PSMKinematics
from dvstear.kinematics.compliance import sagged_pose

Array = NDArray[np.float64]

__all__ = ["CENTRE", "GRAVITY_CART", "JointCorrection"]

#: where the scale errors vanish: outer yaw (rad), outer pitch (rad), insertion (m)
CENTRE = np.array([0.0, 0.0, 0.12])
#: gravity in the patient cart's frame (its base stands level)
GRAVITY_CART = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class JointCorrection:
    """Offsets (rad, rad, m) and scales of yaw, pitch and insertion, and the sag ``k`` (1/m)."""

    kinematics: PSMKinematics
    offset: Array
    scale: Array
    sag_per_m: float

    @staticmethod
    def identity(kinematics: PSMKinematics) -> JointCorrection:
        return JointCorrection(kinematics, np.zeros(3), np.zeros(3), 0.0)

    @staticmethod
    def from_vector(kinematics: PSMKinematics, x: ArrayLike) -> JointCorrection:
        v = np.asarray(x, dtype=np.float64)
        return JointCorrection(kinematics, v[:3].copy(), v[3:6].copy(), float(v[6]))

    def vector(self) -> Array:
        return np.r_[self.offset, self.scale, self.sag_per_m]

    def true_joints(self, q_reported: ArrayLike) -> Array:
        q = np.array(q_reported, dtype=np.float64)
        q[:3] = CENTRE + (q[:3] - self.offset - CENTRE) / (1.0 + self.scale)
        return q

    def ecm_T_psm(self, ecm_T_psm: ArrayLike, q_reported: ArrayLike, cart_T_ecm: ArrayLike) -> Array:
        """The corrected tool pose in the ECM frame from the console's ``measured_cp`` and ``measured_js``.

        The console's pose is ``ecm_T_rcm @ fk(q)``; the RCM pose is kept and the arm's part redone
        with the corrected joints and the sag (gravity from the reported ``cart_T_ecm``).
        """
        T = np.asarray(ecm_T_psm, dtype=np.float64)
        q = np.asarray(q_reported, dtype=np.float64)
        kin = self.kinematics
        ecm_T_rcm = T @ invert(kin.fk(q))
        g_ecm = np.asarray(cart_T_ecm, dtype=np.float64)[:3, :3].T @ GRAVITY_CART
        g_rcm = ecm_T_rcm[:3, :3].T @ g_ecm
        rcm_T_tool, _ = sagged_pose(kin, self.true_joints(q), g_rcm, self.sag_per_m)
        return ecm_T_rcm @ rcm_T_tool

    def ecm_T_psm_many(self, ecm_T_psm: ArrayLike, q_reported: ArrayLike, cart_T_ecm: ArrayLike) -> Array:
        """:meth:`ecm_T_psm` over stacks (N, 4, 4), (N, 6), (N, 4, 4) or one ``cart_T_ecm``."""
        T = np.asarray(ecm_T_psm, dtype=np.float64).reshape(-1, 4, 4)
        Q = np.asarray(q_reported, dtype=np.float64).reshape(len(T), -1)
        C = np.asarray(cart_T_ecm, dtype=np.float64)
        C = np.broadcast_to(C, (len(T), 4, 4)) if C.ndim == 2 else C
        return np.stack([self.ecm_T_psm(T[i], Q[i], C[i]) for i in range(len(T))])

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": "joint offsets and scales (yaw, pitch, insertion), shaft sag",
            "offset": [float(v) for v in self.offset],
            "scale": [float(v) for v in self.scale],
            "sag_per_m": float(self.sag_per_m),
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
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed joint correction ({exc})") from exc
        if not np.isfinite(out.vector()).all() or np.any(np.abs(out.scale) > 0.5):
            raise ValueError(f"joint correction out of range: {out.to_dict()}")
        return out
