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

__all__ = ["compliance_transform", "compliance_transform_many", "sagged_pose", "sagged_pose_many"]


def compliance_transform_many(
    rcm_T_psm: Array, shaft_dir_rcm: Array, gravity_rcm: Array, shaft_length_m: Array, k: float
) -> Array:
    """True tool poses (N, 4, 4) in the RCM frame given the rigid-model poses (N, 4, 4), the shaft
    directions and gravity (N, 3) and the shaft lengths beyond the RCM (N,): sag along gravity
    across the shaft, tilt at the tip."""
    T = np.asarray(rcm_T_psm, dtype=np.float64)
    out = T.copy()
    if k == 0.0:
        return out
    shaft = np.asarray(shaft_dir_rcm, dtype=np.float64)
    g = np.asarray(gravity_rcm, dtype=np.float64)
    length = np.asarray(shaft_length_m, dtype=np.float64)
    g = g - np.einsum("ij,ij->i", g, shaft)[:, None] * shaft
    norm = np.linalg.norm(g, axis=1)
    ok = (norm >= 1e-9) & (length > 0.0)
    if not ok.any():
        return out
    g_hat = g[ok] / norm[ok, None]
    deflection = k * length[ok] ** 2
    tilt = 1.5 * deflection / length[ok]
    axis = np.cross(shaft[ok], g_hat)
    axis /= np.maximum(np.linalg.norm(axis, axis=1), 1e-12)[:, None]
    turn = Rotation.from_rotvec(tilt[:, None] * axis).as_matrix()
    out[ok, :3, :3] = turn @ T[ok, :3, :3]
    out[ok, :3, 3] = T[ok, :3, 3] + deflection[:, None] * g_hat
    return out


def compliance_transform(
    rcm_T_psm: Array, shaft_dir_rcm: Array, gravity_rcm: Array, shaft_length_m: float, k: float
) -> Array:
    """:func:`compliance_transform_many` for one pose."""
    return compliance_transform_many(
        np.asarray(rcm_T_psm, dtype=np.float64)[None],
        np.asarray(shaft_dir_rcm, dtype=np.float64)[None],
        np.asarray(gravity_rcm, dtype=np.float64)[None],
        np.array([shaft_length_m], dtype=np.float64),
        k,
    )[0]


def sagged_pose_many(psm: PSMKinematics, q: Array, gravity_rcm: Array, k: float) -> tuple[Array, Array]:
    """(``rcm_T_tool`` with the sag (N, 4, 4), the DH frames (N, n, 4, 4)) for joints ``q`` (N, 6) and
    gravity (N, 3) or (3,): the shaft is link 3's z axis."""
    qa = np.asarray(q, dtype=np.float64).reshape(-1, 6)
    frames = psm.chain.frames(qa)
    rigid = frames[:, -1] @ psm.tooltip_offset
    shaft = frames[:, 2, :3, 2]
    length = np.linalg.norm(frames[:, 3, :3, 3], axis=1)
    g = np.broadcast_to(np.asarray(gravity_rcm, dtype=np.float64), (qa.shape[0], 3))
    return compliance_transform_many(rigid, shaft, g, length, k), frames


def sagged_pose(psm: PSMKinematics, q: Array, gravity_rcm: Array, k: float) -> tuple[Array, Array]:
    """(``rcm_T_tool`` with the sag, the DH frames) for joints ``q``: the shaft is link 3's z axis."""
    out, frames = sagged_pose_many(psm, np.asarray(q, dtype=np.float64)[None], gravity_rcm, k)
    return out[0], frames[0]
