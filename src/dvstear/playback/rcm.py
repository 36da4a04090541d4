"""RCM-consistent ghosts: the expert's tool pose, held by the novice's own arm.

The paper's ghost is the expert's instrument as it was, shaft and all. On a novice's robot whose
remote centre of motion (RCM) sits elsewhere on the task, that shaft passes through a point the
novice's instrument can never reach: the novice can put the jaws where the ghost's are only with
a wrist the ghost does not show. The ``rcm`` ghost is what the novice's arm would look like
holding the expert's tool pose.

For each recording time ``r`` and PSM, with the novice's RCM in the task frame ``s_T_rcm``
(:meth:`TaskCalibration.s_T_rcm`, from the live arm through the same eq. 1 as its tool)::

    rcm_T_target = inv(s_T_rcm) @ s_T_psm_expert(r)
    q            = IK of the novice's PSM for rcm_T_target, inside its joint limits
                   (position first, then orientation: :func:`psm_ik_closest`)
    s_T_parts    = s_T_rcm @ parts(fk(q), q_wrist)        (paper eq. 2 on the novice's joints)

so the ghost's shaft passes through the novice's RCM by construction, its jaws sit on the expert's
(exactly where reachable), and how far the expert's pose was from reachable is reported per frame
(:class:`Reach`); beyond :data:`WARN_MM` / :data:`WARN_DEG` the ghost is drawn in
:data:`WARNING_COLOR`. Each frame's IK starts from the last one's joints, so a seek, a loop or a
step costs one closed-form solve and playback costs a few Newton steps per PSM.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from dvstear.chain import TaskCalibration
from dvstear.errors import DvstearError, KinematicsError
from dvstear.geometry.transforms import invert
from dvstear.kinematics.arms import PSMKinematics
from dvstear.kinematics.ik import psm_ik_closest
from dvstear.kinematics.tools import instrument_geometry
from dvstear.playback.trajectory import PART_ORDER, GhostTrajectory
from dvstear.sources.base import ArmState

Array = NDArray[np.float64]

__all__ = [
    "GHOST_KINDS",
    "WARNING_COLOR",
    "WARN_DEG",
    "WARN_MM",
    "RcmGhostTrajectory",
    "Reach",
    "live_s_T_rcm",
    "shaft_rcm_distance_m",
]

GHOST_KINDS = ("expert", "rcm")
#: a pose the novice's arm misses by more than this is shown in the warning colour
WARN_MM = 1.0
WARN_DEG = 10.0
WARNING_COLOR = (1.0, 0.25, 0.1)


@dataclass(frozen=True)
class Reach:
    """How far the expert's pose at one time is from what the novice's arm can hold."""

    position_mm: float
    angle_deg: float

    @property
    def warn(self) -> bool:
        return self.position_mm > WARN_MM or self.angle_deg > WARN_DEG


def shaft_rcm_distance_m(s_T_shaft: Array, s_p_rcm: Array) -> float:
    """Distance of the point ``s_p_rcm`` from the shaft's axis (its part frame's z through its origin)."""
    o, z = s_T_shaft[:3, 3], s_T_shaft[:3, 2]
    d = np.asarray(s_p_rcm, dtype=np.float64) - o
    return float(np.linalg.norm(d - (d @ z) * z))


def live_s_T_rcm(
    calibration: TaskCalibration,
    states: dict[str, ArmState],
    ecm: ArmState,
    kinematics: dict[str, PSMKinematics],
) -> dict[str, Array]:
    """Each live PSM's RCM in the task frame from one sample of it and of the ECM (setup joints are
    still during a session: one sample is enough, and the ECM's motion cancels through eq. 1)."""
    out = {}
    if ecm.measured_cp is None:
        raise DvstearError("the rcm ghost needs the live ECM pose (none read yet)")
    for psm, kin in kinematics.items():
        st = states.get(psm)
        if st is None or not st.valid or st.measured_cp is None:
            raise DvstearError(f"the rcm ghost needs {psm}'s live kinematics (no valid sample read yet)")
        q = np.asarray(st.joint_positions, dtype=np.float64)[: kin.n_joints]
        if q.size != kin.n_joints or not np.isfinite(q).all():
            raise DvstearError(f"{psm}'s measured_js has {q.size} finite joints, its arm has {kin.n_joints}")
        out[psm] = calibration.s_T_rcm(psm, ecm.measured_cp, st.measured_cp, kin.fk(q))
    return out


class RcmGhostTrajectory(GhostTrajectory):
    """``base``'s tool poses, held by the novice's arms whose RCMs are at ``s_T_rcm`` (task frame)."""

    def __init__(self, base: GhostTrajectory, s_T_rcm: dict[str, Array], kinematics: dict[str, PSMKinematics]):
        missing = sorted(set(base.psms) - (set(s_T_rcm) & set(kinematics)))
        if missing:
            raise DvstearError(f"the rcm ghost needs the novice's arm and RCM of {missing} (the live PSMs lack them)")
        tracks = {}
        for psm, tr in base.tracks.items():
            try:
                geometry = instrument_geometry(kinematics[psm])
            except KinematicsError as exc:
                raise DvstearError(f"the rcm ghost of {psm}: {exc}") from exc
            tracks[psm] = replace(tr, geometry=geometry)
        super().__init__(tracks, base.segments, base.max_gap_ns)
        self.base = base
        self.kinematics = dict(kinematics)
        self.s_T_rcm = {p: np.asarray(s_T_rcm[p], dtype=np.float64) for p in base.psms}
        self._rcm_T_s = {p: invert(T) for p, T in self.s_T_rcm.items()}
        self._q: dict[str, Array] = {}
        self._cache: dict[str, tuple[int, Array, Array, Reach]] = {}

    def solve(self, psm: str, t_ns: int) -> tuple[Array, Array, Reach] | None:
        """``(s_T_psm of the rcm ghost, its joints, reach)`` at ``t_ns``; None where the recording has no pose."""
        hit = self._cache.get(psm)
        if hit is not None and hit[0] == t_ns:
            return hit[1], hit[2], hit[3]
        target_s = self.base.s_T_psm(psm, t_ns)
        if target_s is None:
            return None
        kin = self.kinematics[psm]
        wanted = self._rcm_T_s[psm] @ target_s
        wrist = self.base.tracks[psm]
        q_ref = self._q.get(psm)
        if q_ref is None:  # the recorded wrist as a first guess for the novice's
            q_ref = np.zeros(kin.n_joints)
            q_ref[2] = 0.5 * (kin.chain.lower[2] + kin.chain.upper[2])
            q_ref[4:6] = wrist.wrist[0]
        q, pos_m, ang_rad = psm_ik_closest(kin, wanted, q_ref)
        self._q[psm] = q
        pose = self.s_T_rcm[psm] @ kin.fk(q)
        reach = Reach(pos_m * 1e3, float(np.degrees(ang_rad)))
        self._cache[psm] = (t_ns, pose, q, reach)
        return pose, q, reach

    def s_T_psm(self, psm: str, t_ns: int) -> Array | None:
        got = self.solve(psm, t_ns)
        return None if got is None else got[0]

    def parts_s(self, psm: str, t_ns: int) -> Array | None:
        got = self.solve(psm, t_ns)
        if got is None:
            return None
        pose, q, _ = got
        jaw = float(np.interp(t_ns, self.tracks[psm].jaw_stamps, self.tracks[psm].jaw))
        parts = self.tracks[psm].geometry.part_poses(pose, float(q[4]), float(q[5]), max(jaw, 0.0))
        return np.stack([parts[p] for p in PART_ORDER])

    def reach(self, psm: str, t_ns: int) -> Reach | None:
        got = self.solve(psm, t_ns)
        return None if got is None else got[2]

    def warning(self, psm: str, t_ns: int) -> bool:
        r = self.reach(psm, t_ns)
        return r is not None and r.warn
