"""The instrument shaft's sag under gravity: one model for the twin's truth and for the correction.

A cantilever with its load at the end (Euler-Bernoulli): the tip drops ``k * L**2`` along gravity
across the shaft and tilts by ``1.5 * deflection / L``, ``L`` the shaft length beyond the RCM.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dvstear.kinematics.arms import PSMKinematics

Array = NDArray[np.float64]

__all__ = ["compliance_transform", "sagged_pose"]


def compliance_transform(
    rcm_T_psm: Array, shaft_dir_rcm: Array, gravity_rcm: Array, shaft_length_m: float, k: float
) -> Array:
    """True tool pose in the RCM frame given the rigid-model pose: sag along gravity, tilt at the tip."""
    if k == 0.0 or shaft_length_m <= 0.0:
        return rcm_T_psm
    g = gravity_rcm - (gravity_rcm @ shaft_dir_rcm) * shaft_dir_rcm
    norm = float(np.linalg.norm(g))
    if norm < 1e-9:
        return rcm_T_psm
    g /= norm
    deflection = k * shaft_length_m**2
    tilt = 1.5 * deflection / shaft_length_m
    axis = np.cross(shaft_dir_rcm, g)
    out = rcm_T_psm.copy()
    turn = Rotation.from_rotvec(tilt * axis / max(float(np.linalg.norm(axis)), 1e-12)).as_matrix()
    out[:3, :3] = turn @ rcm_T_psm[:3, :3]
    out[:3, 3] = rcm_T_psm[:3, 3] + deflection * g
    return out


def sagged_pose(psm: PSMKinematics, q: Array, gravity_rcm: Array, k: float) -> tuple[Array, Array]:
    """(``rcm_T_tool`` with the sag, the DH frames) for joints ``q``: the shaft is link 3's z axis."""
    frames = psm.chain.frames(q)
    rigid = frames[-1] @ psm.tooltip_offset
    shaft = frames[2][:3, 2]
    length = float(np.linalg.norm(frames[3][:3, 3]))
    return compliance_transform(rigid, shaft, gravity_rcm, length, k), frames
