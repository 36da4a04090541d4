"""A recording as a function of recording time: each PSM's four parts in the task frame.

Sampling is by time, never by nearest row: ``s_T_psm`` by SLERP + linear interpolation, the wrist
and jaw joints linearly. Parts are placed by walking backwards from the recorded end-effector pose
(paper eq. 2, :meth:`InstrumentGeometry.part_poses`). Where the recording has a gap (stale or bad
robot data, recorded on ``/dvstear/gaps``) or samples are further apart than ``max_gap_ns``, the
PSM has no pose: its ghost is hidden rather than drawn somewhere interpolated across the hole.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from dvstear.chain import TaskCalibration
from dvstear.errors import DvstearError
from dvstear.geometry.interpolation import PoseSeries, interpolate_vectors
from dvstear.kinematics.tools import InstrumentGeometry, instrument_geometry, psm_for_tool
from dvstear.recording.reader import Recording

Array = NDArray[np.float64]

if TYPE_CHECKING:
    from dvstear.calibration.rig import Rig

__all__ = ["GhostTrajectory", "PsmTrack", "calibration_from_metadata", "calibration_from_rig"]

DEFAULT_TOOL = "LARGE_NEEDLE_DRIVER:420006[1]"

PART_ORDER = ("shaft", "body", "jaw_left", "jaw_right")


def calibration_from_metadata(rec: Recording, api_correction: bool = True) -> TaskCalibration:
    """The constants of eq. 1 the recording was made with (optionally without its API correction)."""
    from dvstear.kinematics.correction import JointCorrection

    md = rec.metadata
    try:
        c_T_ck = {
            p: np.asarray(v["left"]) for p, v in md.get("c_T_ck", md.get("T_cor", {})).items()
        }  # T_cor: before 0.16
        joint = {}
        tools = md.get("tools", {})
        for psm, data in (md.get("joint_correction") or {}).items():
            joint[psm] = JointCorrection.from_dict(psm_for_tool(tools.get(psm, DEFAULT_TOOL)), data)
        if not api_correction:
            c_T_ck, joint = {p: np.eye(4) for p in c_T_ck}, {}
        return TaskCalibration(
            np.asarray(md["lci_T_s"]),
            np.asarray(md["rci_T_s"]),
            np.asarray(md["ecm_T_lc"]),
            np.asarray(md["ecm_T_rc"]),
            np.asarray(md["cart_T_ecmi"]),
            c_T_ck,
            joint,
        )
    except KeyError as exc:
        raise DvstearError(f"{rec.path}: recording metadata lacks {exc}") from exc
    except ValueError as exc:
        raise DvstearError(f"{rec.path}: recording metadata: {exc}") from exc


def calibration_from_rig(rec: Recording, rig: Rig, model: str | None = None) -> TaskCalibration:
    """The constants of eq. 1 for ``rec`` with ``rig``'s calibration: the recording's registration
    (what its cameras measured), the rig's hand-eye, and the rig's corrections (``model``: rigid,
    pose, ``none`` for no API correction, or None for the rig's choice per PSM) carried to the
    recording's ECM pose with that hand-eye. With the rig the recording was made with, this gives
    back what it recorded; with another one (another correction, a hand-eye calibrated again), the
    recording as that rig would have made it."""
    from dvstear.calibration.kinematic_correction import rig_corrections_at

    base = calibration_from_metadata(rec, api_correction=False)
    base = dataclasses.replace(base, ecm_T_lc=rig.ecm_T_c("left"), ecm_T_rc=rig.ecm_T_c("right"))
    if model == "none":
        return base
    tools = rec.metadata.get("tools", {})
    psms = tuple(sorted(t.split("/")[1] for t in rec.poses if t.endswith("/task_cp")))
    T_left, _, joint, models = rig_corrections_at(
        rig, psms, {p: tools.get(p, DEFAULT_TOOL) for p in psms}, base.cart_T_ecmi, model
    )
    return dataclasses.replace(base, c_T_ck_left=T_left, joint=joint, models={p: str(m) for p, m in models.items()})


@dataclass
class PsmTrack:
    psm: str
    poses: PoseSeries  # s_T_psm
    joint_stamps: NDArray[np.int64]
    wrist: Array  # (N, 2) wrist pitch, yaw
    jaw_stamps: NDArray[np.int64]
    jaw: Array  # (N,)
    geometry: InstrumentGeometry
    holes: list[tuple[int, int]]  # [start, end) where there is no valid pose


class GhostTrajectory:
    """Per PSM, the parts in the task frame at any recording time."""

    def __init__(self, tracks: dict[str, PsmTrack], segments: list[tuple[str, int]], max_gap_ns: int = 60_000_000):
        if not tracks:
            raise DvstearError("no PSM in this recording has task-frame poses to replay")
        self.tracks = tracks
        self.segments = sorted(segments, key=lambda s: s[1])
        self.max_gap_ns = int(max_gap_ns)
        self.start_ns = min(t.poses.start_ns for t in tracks.values())
        self.end_ns = max(t.poses.end_ns for t in tracks.values())

    @property
    def psms(self) -> tuple[str, ...]:
        return tuple(self.tracks)

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns

    @classmethod
    def from_recording(
        cls,
        rec: Recording,
        psms: tuple[str, ...] | None = None,
        api_correction: bool = True,
        calibration: TaskCalibration | None = None,
    ) -> GhostTrajectory:
        """Tracks of the PSMs in ``rec`` (all, or ``psms``).

        ``api_correction=False`` recomputes ``s_T_psm`` from the raw ``/PSMx/measured_cp`` and
        ``/ECM/measured_cp`` with the recording's constants but no API correction (for comparison);
        ``calibration`` recomputes them with other constants (another correction model, say).
        """
        tools = rec.metadata.get("tools", {})
        recorded = sorted(t.split("/")[1] for t in rec.poses if t.endswith("/task_cp"))
        names = psms or tuple(recorded)
        tracks: dict[str, PsmTrack] = {}
        cal = (
            calibration
            if calibration is not None
            else (None if api_correction else calibration_from_metadata(rec, api_correction=False))
        )
        for psm in names:
            topic = f"/{psm}/task_cp"
            if topic not in rec.poses or len(rec.stamps[topic]) < 2:
                raise DvstearError(f"{rec.path}: no {topic} to replay (PSMs here: {recorded})")
            stamps, s_T = rec.stamps[topic], rec.poses[topic]
            if cal is not None:
                stamps, s_T = _recompute(rec, psm, cal)
            js = f"/{psm}/measured_js"
            jaw = f"/{psm}/jaw/measured_js"
            if js not in rec.joints or len(rec.joints[js]) < 1:
                raise DvstearError(f"{rec.path}: no {js}: the wrist of the ghost cannot be posed")
            geometry = _geometry(tools.get(psm, DEFAULT_TOOL))
            holes = [
                (int(g["start_ns"]), int(g["end_ns"]))
                for g in rec.gaps
                if g.get("stream") in (psm, topic, f"/{psm}/measured_cp")
            ]
            jaw_st = rec.stamps.get(jaw, rec.stamps[js][:1])
            jaw_v = rec.joints[jaw][:, 0] if jaw in rec.joints else np.zeros(len(jaw_st))
            tracks[psm] = PsmTrack(
                psm, PoseSeries(stamps, s_T), rec.stamps[js], rec.joints[js][:, 4:6], jaw_st, jaw_v, geometry, holes
            )
        segs = [(str(s["name"]), int(s["stamp_ns"])) for s in rec.segments if "stamp_ns" in s]
        return cls(tracks, segs)

    def valid(self, psm: str, t_ns: int) -> bool:
        tr = self.tracks[psm]
        st = tr.poses.stamps_ns
        if t_ns < st[0] or t_ns > st[-1]:
            return False
        if any(a <= t_ns < b for a, b in tr.holes):
            return False
        i = int(np.searchsorted(st, t_ns, side="right"))
        if i == 0 or i >= len(st):
            return True  # exactly on the last sample
        return int(st[i] - st[i - 1]) <= self.max_gap_ns

    def s_T_psm(self, psm: str, t_ns: int) -> Array | None:
        if not self.valid(psm, t_ns):
            return None
        return self.tracks[psm].poses.at(t_ns)

    def parts_s(self, psm: str, t_ns: int) -> Array | None:
        """(4, 4, 4) ``s_T_part`` in :data:`PART_ORDER`, or None where the PSM has no valid pose."""
        tr = self.tracks[psm]
        pose = self.s_T_psm(psm, t_ns)
        if pose is None:
            return None
        wrist = interpolate_vectors(tr.joint_stamps, tr.wrist, t_ns, extrapolate="clamp")
        jaw = float(interpolate_vectors(tr.jaw_stamps, tr.jaw[:, None], t_ns, extrapolate="clamp")[0])
        parts = tr.geometry.part_poses(pose, float(wrist[0]), float(wrist[1]), max(jaw, 0.0))
        return np.stack([parts[p] for p in PART_ORDER])

    def warning(self, psm: str, t_ns: int) -> bool:
        """Whether the ghost of ``psm`` at ``t_ns`` should be drawn in the warning colour (the
        recorded pose is shown as recorded: never)."""
        return False

    def segment_at(self, t_ns: int) -> str | None:
        name = None
        for n, s in self.segments:
            if s <= t_ns:
                name = n
        return name


def _geometry(tool_key: str) -> InstrumentGeometry:
    """The instrument's geometry from its tool key."""
    try:
        return instrument_geometry(psm_for_tool(tool_key))
    except DvstearError as exc:
        raise DvstearError(f"cannot build the ghost of tool {tool_key!r}: {exc}") from exc


def _recompute(rec: Recording, psm: str, cal: TaskCalibration) -> tuple[NDArray[np.int64], Array]:
    cp, js = f"/{psm}/measured_cp", f"/{psm}/measured_js"
    if cp not in rec.poses or "/ECM/measured_cp" not in rec.poses:
        raise DvstearError(f"{rec.path}: raw {cp} and /ECM/measured_cp are needed to recompute the task poses")
    ecm = PoseSeries(rec.stamps["/ECM/measured_cp"], rec.poses["/ECM/measured_cp"])
    stamps = rec.stamps[f"/{psm}/task_cp"]  # the samples the recorder accepted
    ok = np.isin(rec.stamps[cp], stamps)
    joints = dirs = None
    if psm in cal.joint:  # a pose-dependent correction: the joints of the same ticks
        if js not in rec.joints:
            raise DvstearError(f"{rec.path}: no {js}: the pose-dependent correction needs the joints")
        ok &= np.isin(rec.stamps[cp], rec.stamps[js])
        at = np.searchsorted(rec.stamps[js], rec.stamps[cp][ok])
        joints = rec.joints[js][at]
        dirs = cal.joint[psm].leads(rec.joints[js])[at]  # backlash: the play operator over the whole stream
    st = rec.stamps[cp][ok]
    cart_T_ecm = ecm.at(st, extrapolate="clamp")
    return st, cal.s_T_psm(psm, cart_T_ecm, rec.poses[cp][ok], joints, dirs)
