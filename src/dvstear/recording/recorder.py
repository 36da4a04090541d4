"""The recorder: robot data to a task-frame recording, with nothing invalid recorded as valid.

Every sample is checked before it is written: stamp 0 (the dVRK's "no data"), NaN or non-rigid
poses, stamps going backwards or jumping, and silence longer than ``stale_s`` are recorded as gaps
on ``/dvstear/gaps`` with their reason, never as samples. ``/PSMx/task_cp`` is eq. 1 of
:mod:`dvstear.chain` with the ECM pose of the same tick.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dvstear import __version__
from dvstear.chain import TaskCalibration
from dvstear.geometry.transforms import is_rigid
from dvstear.kinematics.correction import BacklashTracker
from dvstear.recording.collision_sensor import CollisionSensor
from dvstear.recording.writer import RecordingWriter
from dvstear.sources.base import ArmState, ButtonEvent, RobotSource

log = logging.getLogger(__name__)

__all__ = ["Recorder", "RecorderStats"]


#: a PSM sample pairs with an ECM pose at most this far from it in stamps (two 100 Hz ticks)
ECM_PAIR_NS = 20_000_000
#: task poses are computed this many samples of an arm at a time (eq. 1 with a pose-dependent
#: correction costs 200 times more sample by sample than in a stack); written before the chunk of
#: their samples is closed, so a chunk on disk holds the task poses of its samples
TASK_BATCH = 16


@dataclass
class RecorderStats:
    samples: dict[str, int] = field(default_factory=dict)
    gaps: list[dict[str, Any]] = field(default_factory=list)
    #: per arm, the stamps of its first and its last valid sample recorded
    span_ns: dict[str, list[int]] = field(default_factory=dict)


@dataclass
class _ArmTrack:
    last_ns: int = 0
    gap_start: int | None = None
    gap_reason: str = ""
    gap_detected: int | None = None  # when the recorder noticed (clock of the source)


class Recorder:
    """Records from a :class:`RobotSource` into a :class:`RecordingWriter`."""

    def __init__(
        self,
        source: RobotSource,
        writer: RecordingWriter,
        calibration: TaskCalibration,
        task_name: str,
        psms: tuple[str, ...] = ("PSM1", "PSM3"),
        stale_s: float = 0.1,
        max_jump_s: float = 1.0,
        collision: CollisionSensor | None = None,
        segment_button: str | None = None,
        segment_names: tuple[str, ...] = ("start", "half_way", "end"),
        start_ns: int | None = None,
    ) -> None:
        """``start_ns``: the recording's start; what the source still holds from before it (queued
        while the task was being registered) is not part of the recording and is skipped."""
        self.source, self.writer, self.cal = source, writer, calibration
        self.psms = psms
        self.task_frame = f"task/{task_name}"
        self.stale_ns = int(stale_s * 1e9)
        self.max_jump_ns = int(max_jump_s * 1e9)
        self.collision = collision
        self.segment_button = segment_button
        self.segment_names = segment_names
        self.segments_marked = 0
        self.start_ns = start_ns
        self.skipped_before_start = 0
        self._backlash: dict[str, BacklashTracker] = {}  # the play operator's state per PSM
        self._tracks = {arm: _ArmTrack() for arm in ("ECM", *psms)}
        # the ECM sample the session's registration last saw: the first PSM samples pair with it
        self._ecm: ArmState | None = source.latest("ECM")
        #: PSM samples waiting for the ECM pose of their time (see :meth:`_write`)
        self._pending: list[ArmState] = []
        #: per PSM, samples paired with their ECM pose whose task pose is not written yet
        self._ready: dict[str, list[tuple[int, Any, Any, Any, Any]]] = {arm: [] for arm in psms}
        writer.before_flush.append(self._write_task_poses)
        self.stats = RecorderStats(samples=dict.fromkeys(("ECM", *psms), 0))
        self._collision_gap: tuple[int, str] | None = None
        if collision is not None and not collision.connected:
            self._collision_gap = (source.clock.now_ns(), "not connected when the recording started")
        self._collision_last = 0

    def mark_segment(self, name: str, stamp_ns: int) -> None:
        self.writer.write_json("/dvstear/segments", stamp_ns, {"name": name, "stamp_ns": int(stamp_ns)})

    def _gap(self, arm: str, start: int, end: int, reason: str, detected: int | None = None) -> None:
        doc = {"stream": arm, "start_ns": int(start), "end_ns": int(end), "reason": reason}
        if detected is not None:
            doc["detected_ns"] = int(detected)
        self.writer.write_json("/dvstear/gaps", max(int(end), 1), doc)
        self.stats.gaps.append(doc)
        log.warning("gap in %s: %s (%.3f s)", arm, reason, (end - start) * 1e-9)

    def _bad(self, arm: str, stamp: int, reason: str) -> None:
        tr = self._tracks[arm]
        if tr.gap_start is None:
            tr.gap_start, tr.gap_reason = (stamp if stamp else tr.last_ns), reason
            tr.gap_detected = self.source.clock.now_ns()

    def _good(self, arm: str, stamp: int) -> None:
        tr = self._tracks[arm]
        if tr.gap_start is not None:
            if tr.gap_reason.startswith("stale") and stamp - tr.gap_start <= self.stale_ns:
                pass  # the samples were continuous, only the reading was late (a busy machine): no gap
            else:
                self._gap(arm, tr.gap_start, stamp, tr.gap_reason, tr.gap_detected)
            tr.gap_start = tr.gap_detected = None
        tr.last_ns = stamp

    def _check(self, m: ArmState) -> str | None:
        if m.stamp_ns == 0 or m.measured_cp is None:
            return "invalid sample (stamp 0)"
        if not np.isfinite(m.measured_cp).all() or not np.isfinite(m.joint_positions).all():
            return "NaN in the pose or joints"
        if not is_rigid(m.measured_cp, tol=1e-4):
            return "non-rigid pose"
        tr = self._tracks[m.arm]
        if tr.last_ns and m.stamp_ns <= tr.last_ns:
            return "clock went backwards"
        if tr.last_ns and m.stamp_ns - tr.last_ns > self.max_jump_ns:
            return "clock jump"
        return None

    def step(self, timeout_s: float = 0.1) -> int:
        """Read what the source has and record it; returns the number of messages handled."""
        msgs = self.source.read(timeout_s)
        now = self.source.clock.now_ns()
        for m in msgs:
            if self.start_ns is not None and m.stamp_ns < self.start_ns and m.stamp_ns != 0:
                if isinstance(m, ArmState) and m.arm == "ECM" and m.measured_cp is not None:
                    self._ecm = m  # the first PSM samples pair with the latest ECM pose
                self.skipped_before_start += 1
                continue
            if isinstance(m, ButtonEvent):
                self.writer.write_joy(f"/console/{m.button}", m.stamp_ns, m.state)
                if m.button == self.segment_button and m.state == 2 and self.segments_marked < len(self.segment_names):
                    self.mark_segment(
                        self.segment_names[self.segments_marked], m.stamp_ns
                    )  # a quick tap marks the next segment
                    self.segments_marked += 1
                continue
            if m.arm not in self._tracks:
                continue
            reason = self._check(m)
            if reason is not None:
                if reason == "clock jump":  # the samples are fine; the time between them is missing
                    if self._tracks[m.arm].gap_start is None:  # (an open stale gap already covers it)
                        self._gap(m.arm, self._tracks[m.arm].last_ns, m.stamp_ns, reason)
                    self._tracks[m.arm].last_ns = m.stamp_ns
                else:
                    self._bad(m.arm, m.stamp_ns, reason)
                    continue
            self._write(m)
            self._good(m.arm, m.stamp_ns)
        # silence: a stream that has not spoken for stale_s is a gap until it comes back
        for _arm, tr in self._tracks.items():
            if tr.last_ns and tr.gap_start is None and now - tr.last_ns > self.stale_ns:
                tr.gap_start, tr.gap_reason = (
                    tr.last_ns,
                    f"stale: no message for more than {self.stale_ns / 1e6:.0f} ms",
                )
                tr.gap_detected = now
        if self.collision is not None:
            self._collision(now)
        return len(msgs)

    def _collision(self, now: int) -> None:
        sensor = self.collision
        assert sensor is not None
        while not sensor.events.empty():
            kind, stamp, detail = sensor.events.get()
            if kind == "disconnected" and self._collision_gap is None:
                self._collision_gap = (stamp, detail)
            elif kind == "continuous":
                self._collision_gap = None  # late lines, none missing: no gap
            elif kind == "hole":  # samples missing between two that came (detail: the later stamp)
                self._gap("collision", stamp, int(detail), "collision sensor: samples missing")
            elif kind == "connected" and self._collision_gap is not None:
                self._gap(
                    "collision",
                    self._collision_gap[0],
                    stamp,
                    f"collision sensor disconnected ({self._collision_gap[1]})",
                )
                self._collision_gap = None
        last = self._collision_last
        for s in sensor.drain():
            if s.stamp_ns > last and (self.start_ns is None or s.stamp_ns >= self.start_ns):  # never out of order
                self.writer.write_bool("/collision", s.stamp_ns, s.contact)
                last = s.stamp_ns
        self._collision_last = last

    def _write(self, m: ArmState) -> None:
        w = self.writer
        assert m.measured_cp is not None
        if m.arm == "ECM":
            self._ecm = m
            w.write_pose("/ECM/measured_cp", m.stamp_ns, m.measured_cp, "Cart")
            w.write_joints("/ECM/measured_js", m.stamp_ns, m.joint_names, m.joint_positions)
            self._pair_pending(m)
        else:
            w.write_pose(f"/{m.arm}/measured_cp", m.stamp_ns, m.measured_cp, "ECM")
            w.write_joints(f"/{m.arm}/measured_js", m.stamp_ns, m.joint_names, m.joint_positions)
            if m.jaw is not None:
                w.write_joints(f"/{m.arm}/jaw/measured_js", m.stamp_ns, ("jaw",), [m.jaw])
            ecm = self._ecm
            if (
                any(p.arm == m.arm for p in self._pending)
                or ecm is None
                or ecm.measured_cp is None
                or (ecm.stamp_ns < m.stamp_ns - ECM_PAIR_NS)
            ):
                # this tick's ECM pose has not come yet (over ROS the topics arrive in any order):
                # the sample waits for it, behind any of its arm's samples already waiting
                self._pending.append(m)
            elif ecm.stamp_ns > m.stamp_ns + ECM_PAIR_NS:
                self._bad(m.arm, m.stamp_ns, "no ECM pose at this time")
            else:
                self._task_pose(m, ecm)
        self.stats.samples[m.arm] += 1
        span = self.stats.span_ns.setdefault(m.arm, [m.stamp_ns, m.stamp_ns])
        span[1] = max(span[1], m.stamp_ns)

    def _pair_pending(self, ecm: ArmState) -> None:
        """The waiting PSM samples this ECM pose is for (within :data:`ECM_PAIR_NS`); those it has
        passed by more had no ECM pose at their time (a gap)."""
        keep: list[ArmState] = []
        for p in self._pending:
            if any(k.arm == p.arm for k in keep):
                keep.append(p)  # its arm's earlier sample still waits: in order
            elif abs(ecm.stamp_ns - p.stamp_ns) <= ECM_PAIR_NS:
                self._task_pose(p, ecm)
            elif ecm.stamp_ns > p.stamp_ns + ECM_PAIR_NS:
                self._bad(p.arm, p.stamp_ns, "no ECM pose at this time")
            else:
                keep.append(p)
        self._pending = keep

    def _task_pose(self, m: ArmState, ecm: ArmState) -> None:
        """Eq. 1 for a PSM sample with the ECM pose of its time, written as ``task_cp``."""
        assert m.measured_cp is not None and ecm.measured_cp is not None
        joints = lead = None
        if m.arm in self.cal.joint:  # a pose-dependent correction needs this tick's joints
            joints = m.joint_positions
            if joints is None or len(joints) < 6 or not np.isfinite(joints).all():
                self._bad(m.arm, m.stamp_ns, "no valid measured_js for the pose-dependent correction")
                return
            tracker = self._backlash.get(m.arm)
            if tracker is None:
                tracker = self._backlash[m.arm] = self.cal.joint[m.arm].tracker()
            lead = tracker.update(joints)
        ready = self._ready[m.arm]
        ready.append((m.stamp_ns, ecm.measured_cp, m.measured_cp, joints, lead))
        if len(ready) >= TASK_BATCH:
            self._write_task_poses(m.arm)

    def _write_task_poses(self, arm: str | None = None) -> None:
        """The task poses of the samples waiting (of ``arm``, or all), eq. 1 on their stack."""
        for psm in (arm,) if arm is not None else self.psms:
            ready = self._ready[psm]
            if not ready:
                continue
            self._ready[psm] = []
            stamps, cart_T_ecm, ecm_T_psm, joints, leads = zip(*ready, strict=True)
            with_joints = psm in self.cal.joint
            poses = self.cal.s_T_psm(
                psm,
                np.stack(cart_T_ecm),
                np.stack(ecm_T_psm),
                np.stack(joints) if with_joints else None,
                np.stack(leads) if with_joints and leads[0] is not None else None,
            )
            for stamp, s_T_psm in zip(stamps, poses, strict=True):
                self.writer.write_pose(f"/{psm}/task_cp", stamp, s_T_psm, self.task_frame)

    def close(self) -> None:
        now = self.source.clock.now_ns()
        for p in self._pending:  # the recording ended before their ECM pose came
            self._bad(p.arm, p.stamp_ns, "no ECM pose at this time")
        self._pending = []
        if self.collision is not None:
            self._collision(now)  # what the sensor still had
            if self._collision_gap is None and self._collision_last and now - self._collision_last > self.stale_ns:
                self._gap("collision", self._collision_last, now, "collision sensor: no samples at the end")
        if self._collision_gap is not None:
            self._gap(
                "collision", self._collision_gap[0], now, f"collision sensor disconnected ({self._collision_gap[1]})"
            )
        for arm, tr in self._tracks.items():
            if tr.gap_start is not None:
                self._gap(arm, tr.gap_start, now, tr.gap_reason, tr.gap_detected)
        self.writer.close()


def _models_said(cal: TaskCalibration) -> str:
    """The correction model of the recording: one name when every PSM has the same, else per PSM."""
    used = {p: cal.models.get(p, "pose" if p in cal.joint else "rigid") for p in cal.c_T_ck_left}
    names = set(used.values())
    if len(names) <= 1:
        return names.pop() if names else "rigid"
    return ", ".join(f"{p} {m}" for p, m in used.items())


def recording_metadata(
    cal: TaskCalibration,
    task_raw: dict[str, Any],
    tools: dict[str, str],
    setup: str,
    start_ns: int,
    c_T_ck_right: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    serials: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The constants a recording carries (so it can be re-processed or replayed anywhere).

    ``extra`` adds keys: ``oracle_calibration`` (True: made with the twin's truth as calibration,
    no figure about calibration may come from it), ``twin`` (the twin's setup, seed, error profile).
    """

    def m(T: Any) -> list[list[float]]:
        return np.asarray(T, dtype=np.float64).tolist()

    marks = {"accepted_implausible": list(cal.accepted_implausible)} if cal.accepted_implausible else {}
    return {
        **marks,
        "software_version": __version__,
        "start_ns": int(start_ns),
        "setup": setup,
        "tools": tools,
        **({"serials": dict(serials)} if serials else {}),
        "task": task_raw,
        "lci_T_s": m(cal.lci_T_s),
        "rci_T_s": m(cal.rci_T_s),
        "ecm_T_lc": m(cal.ecm_T_lc),
        "ecm_T_rc": m(cal.ecm_T_rc),
        "cart_T_ecmi": m(cal.cart_T_ecmi),
        "c_T_ck": {
            psm: {"left": m(T), **({"right": m(c_T_ck_right[psm])} if c_T_ck_right and psm in c_T_ck_right else {})}
            for psm, T in cal.c_T_ck_left.items()
        },
        # the pose-dependent correction per PSM (absent: the paper's rigid c_T_ck alone)
        "joint_correction": {psm: jc.to_dict() for psm, jc in cal.joint.items()},
        "correction_model": _models_said(cal),
        "oracle_calibration": False,
        **(extra or {}),
    }
