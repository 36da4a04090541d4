"""A playback session: a recording's ghosts over a source's live video, with its calibration and controls.

What ``dvstear play``, the demo and the UI share: register the task now (with a rig, or the twin's
truth for a demo), build the compositor, the outputs (MP4 files, a window, the source's AR
output), the optional live validation overlay, the player and its :class:`PlaybackControls`, and
summarise the run as one document.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dvstear.calibration.rig import Rig
from dvstear.camera.model import for_video
from dvstear.chain import TaskCalibration
from dvstear.errors import DvstearError
from dvstear.playback.clock import PlaybackClock
from dvstear.playback.controls import PlaybackControls
from dvstear.playback.trajectory import GhostTrajectory
from dvstear.recording.reader import Recording
from dvstear.sources.base import FrameSink, StereoFrame
from dvstear.sources.bundle import Sources

log = logging.getLogger(__name__)

__all__ = ["PlaybackOptions", "PlaybackSession", "start_of"]


@dataclass
class PlaybackOptions:
    """How to play: speed, loop, where to start, which ghosts and how they look, where frames go."""

    speed: float = 1.0
    loop: bool = False
    start: str | None = None  # a segment name or seconds into the recording
    psms: tuple[str, ...] | None = None  # the ghosts to show (default: every PSM of the recording)
    hidden: set[str] = field(default_factory=set)  # PSM1, PSM3/shaft...
    opacity_scale: float | None = None
    cad: dict[str, str] = field(default_factory=dict)
    msaa: int = 4
    layer_scale: int | str = "auto"
    validate: bool = False
    out: Path | None = None
    fps: float = 15.0
    window: bool = False
    publish: bool = True  # the source's AR output (ROS image topics)
    #: ``expert``: the recorded instrument, shaft and all (the paper's); ``rcm``: the expert's tool
    #: pose held by the novice's own arm, its shaft through the novice's RCM (:mod:`dvstear.playback.rcm`)
    ghost: str = "expert"
    #: where the task is seen from: ``kinematic`` (eq. 3, the paper's), ``visual`` (the live markers),
    #: ``fused`` (the kinematics corrected by the markers): :mod:`dvstear.registration.tracking`
    ecm_tracking: str = "kinematic"
    #: a consensus recording's spread as a translucent tube around the ghost's tip path
    spread: bool = False
    #: score the live instruments against the ghosts (:mod:`dvstear.playback.follow`) and show the cue
    follow: bool = True
    #: use a rig made on another robot (``--other-robot``)
    other_robot: bool = False


def start_of(arg: str | None, traj: GhostTrajectory) -> int | None:
    """``--start``: a segment of the recording or seconds into it, as a recording stamp."""
    if arg is None:
        return None
    for name, stamp in traj.segments:
        if name == arg:
            return stamp
    try:
        return traj.start_ns + int(float(arg) * 1e9)
    except ValueError:
        names = [n for n, _ in traj.segments]
        raise DvstearError(f"start {arg!r} is neither a segment of this recording ({names}) nor seconds") from None


def reach_summary(rows: list[tuple[float, float, bool]]) -> dict[str, Any]:
    """How far the expert's poses were from the novice's reach over a playback (per frame rows)."""
    a = np.asarray([(p, d) for p, d, _ in rows], dtype=np.float64).reshape(-1, 2)

    def stats(v: Any) -> dict[str, float]:
        return {"mean": float(v.mean()), "p95": float(np.percentile(v, 95)), "max": float(v.max())}

    return {
        "position_mm": stats(a[:, 0]),
        "angle_deg": stats(a[:, 1]),
        "warned_fraction": float(np.mean([w for _, _, w in rows])),
        "frames": len(rows),
    }


def rcm_trajectory(
    traj: GhostTrajectory, calibration: TaskCalibration, sources: Sources, psms: tuple[str, ...], wait_s: float = 3.0
) -> GhostTrajectory:
    """``traj``'s ghosts of ``psms`` held by the live arms (:class:`~dvstear.playback.rcm.RcmGhostTrajectory`):
    their RCMs from the live kinematics (read for up to ``wait_s`` if none has come yet)."""
    from dvstear.kinematics.tools import psm_for_tool
    from dvstear.playback.rcm import RcmGhostTrajectory, live_s_T_rcm
    from dvstear.playback.trajectory import DEFAULT_TOOL

    robot = sources.robot
    absent = sorted(set(psms) - set(sources.psms))
    if absent:
        raise DvstearError(
            f"--ghost rcm: this session has no live {absent} to hold the ghost (live: {list(sources.psms)})"
        )
    deadline = time.monotonic() + wait_s
    while any(robot.latest(a) is None for a in (*psms, "ECM")) and time.monotonic() < deadline:
        robot.read(timeout_s=0.05)
    states = {p: st for p in psms if (st := robot.latest(p)) is not None}
    ecm = robot.latest("ECM")
    if ecm is None:
        raise DvstearError("--ghost rcm: no live ECM pose was read")
    kin = {p: psm_for_tool(sources.tools.get(p, DEFAULT_TOOL)) for p in psms}
    s_T_rcm = live_s_T_rcm(calibration, states, ecm, kin)
    for p, T in s_T_rcm.items():
        log.info("rcm ghost: %s's RCM at %s mm in the task frame", p, np.round(T[:3, 3] * 1e3, 1).tolist())
    sub = GhostTrajectory({p: traj.tracks[p] for p in psms}, traj.segments, traj.max_gap_ns)
    return RcmGhostTrajectory(sub, s_T_rcm, kin)


class PlaybackSession:
    """Plays ``recording`` over ``sources`` (started) with the calibration of ``rig``.

    Without a rig only the twin can play (its true calibration, for demos; the run says so in
    :attr:`oracle`).
    """

    def __init__(
        self,
        sources: Sources,
        recording: Recording,
        rig: Rig | None,
        options: PlaybackOptions,
        calibration: tuple[TaskCalibration, bool] | None = None,
    ) -> None:
        """``calibration``: a registration already made on these sources (the operator app registers
        once for the live view, the validation and every playback): eq. 1's constants and whether
        they are the twin's truth. Without it the task is registered now."""
        from dvstear.calibration.session import calibrate_session
        from dvstear.playback.compositor import Compositor
        from dvstear.playback.outputs import StereoMp4Output, WindowOutput
        from dvstear.playback.player import Player
        from dvstear.render.ghost import GhostStyle

        if not options.speed > 0:
            raise DvstearError("the playback speed must be positive")
        self.sources, self.options = sources, options
        self.traj = traj = recorded = GhostTrajectory.from_recording(recording)
        self.psms = tuple(options.psms) if options.psms else traj.psms
        style = GhostStyle(hidden=set(options.hidden))
        if options.opacity_scale is not None:
            style.opacity = {k: min(1.0, v * options.opacity_scale) for k, v in style.opacity.items()}
        video = sources.require_video()
        task = sources.task
        if task is None:
            raise DvstearError("the playback needs the task (from the source or the recording's metadata)")
        live_psms = sources.psms
        self.oracle = rig is None
        if calibration is not None:
            cal, self.oracle = calibration
            cams = (rig.camera("left"), rig.camera("right")) if rig is not None and not self.oracle else video.cameras
        else:
            if rig is None and sources.oracle is not None:
                log.warning("no rig: using the twin's true calibration (demo only)")
            session = calibrate_session(sources, rig, video=video, other_robot=options.other_robot)
            cal, cams = session.calibration, session.cameras
        self.calibration = cal
        if options.ghost not in ("expert", "rcm"):
            raise DvstearError(f"unknown ghost {options.ghost!r} (expert or rcm)")
        if options.ghost == "rcm":
            self.traj = traj = rcm_trajectory(traj, cal, sources, self.psms)
        live = video.cameras
        w, h = live[0].size
        cams = for_video(cams, (w, h))
        self.size = (w, h)
        self.clock = PlaybackClock(
            traj.start_ns, traj.end_ns, speed=options.speed, loop=options.loop, segments=tuple(traj.segments)
        )
        self.compositor = Compositor(
            traj,
            cal,
            cams,
            style=style,
            psms=self.psms,
            cad=options.cad or None,
            samples=options.msaa,
            layer_scale=options.layer_scale,
        )
        self.spread = None
        if options.spread:
            from dvstear.playback.spread import SpreadTube

            self.spread = SpreadTube(recording, recorded)  # the recorded tips (an rcm ghost keeps them)
        #: the tube drawn (the operator app toggles it)
        self.show_spread = True
        if options.ecm_tracking != "kinematic":
            from dvstear.registration.tracking import TaskTracker

            self.compositor.tracker = TaskTracker(cal, cams, task, options.ecm_tracking)
        self.outputs: list[FrameSink] = []
        self.videos: dict[str, str] = {}
        if options.out:
            mp4 = StereoMp4Output(options.out, w, h, options.fps)
            self.outputs.append(mp4)
            self.videos = {k: str(v) for k, v in mp4.paths.items()}
        self.controls = PlaybackControls(self.clock)
        if options.window:
            self.outputs.append(WindowOutput(on_key=self.controls.key))
        if options.publish:
            ar = sources.ar_output()
            if ar is not None:
                self.outputs.append(ar)
        self.validator = None
        #: the overlay drawn when there is a validator (the operator app toggles it)
        self.show_validation = True
        #: the follow cue drawn in both eyes (the operator app toggles it)
        self.show_follow = True
        self.validation: list[dict[str, Any]] = []
        #: per PSM of an rcm ghost, each frame's (position mm, angle deg, warned)
        self.reach: dict[str, list[tuple[float, float, bool]]] = {}
        if options.validate:
            from dvstear.playback.validation import LiveValidator

            geos = {p: traj.tracks[p].geometry for p in live_psms if p in traj.tracks}
            self.validator = LiveValidator(cal, cams, geos, dict(task.fiducials), ctx=self.compositor.renderer.ctx)
        latency = rig.video_latency_ns() if rig is not None and rig.has_video_latency() else 0
        self.player = Player(
            video,
            sources.robot,
            self.compositor,
            self.clock,
            self.outputs,
            on_frame=self._on_frame,
            video_latency_ns=latency,
        )
        self.controls.player = self.player
        self.follow = None
        followed = tuple(p for p in live_psms if p in traj.tracks and p in self.psms)
        if options.follow and followed:
            from dvstear.playback.follow import FollowScorer

            self.follow = FollowScorer(traj, cal, followed)
            self.player.arm_observers.append(self._observe)
        start = start_of(options.start, traj)
        if start is not None:
            self.clock.cue(start)

    def _observe(self, m: Any) -> None:
        """A live sample: scored against the ghost the clock showed at its stamp."""
        if self.follow is None or m.arm == "ECM" or not m.valid:
            return
        if not self.follow.due(m.arm, m.stamp_ns):  # the scorer's rate: only the backlash state
            self.follow.chain.track(m.arm, m.joint_positions)
            return
        cart_T_ecm = self.player.ecm.at(m.stamp_ns)
        if cart_T_ecm is not None:
            self.follow.add(
                m.arm, m.stamp_ns, self.clock.position(m.stamp_ns), cart_T_ecm, m.measured_cp, m.joint_positions
            )

    def _on_frame(self, frame: StereoFrame, rec_ns: int, images: Any) -> None:
        if self.spread is not None and self.show_spread:
            cart_T_ecm = self.player.ecm.at(frame.stamp_ns - self.player.video_latency_ns)
            if cart_T_ecm is not None:
                self.spread.draw(images, self.compositor.eye_T_s(cart_T_ecm), self.compositor.cameras, rec_ns)
        if self.follow is not None and self.show_follow:
            from dvstear.playback.follow import draw_cues

            draw_cues(images, [c for p in self.follow.psms if (c := self.follow.cue(p)) is not None])
        from dvstear.playback.rcm import RcmGhostTrajectory

        if isinstance(self.traj, RcmGhostTrajectory):
            for p in self.compositor.psms:
                r = self.traj.reach(p, rec_ns)
                if r is not None:
                    self.reach.setdefault(p, []).append((r.position_mm, r.angle_deg, r.warn))
        v = self.validator
        if v is None or not self.show_validation:
            return
        cart_T_ecm = self.player.ecm.at(frame.stamp_ns)
        states = {p: s for p in v.psms if (s := self.sources.robot.latest(p)) is not None}
        if cart_T_ecm is not None:
            v.draw(images[0], images[1], cart_T_ecm, states)
            if self.sources.twin is not None:
                self.validation.append(
                    v.errors_against_truth(cart_T_ecm, states, self.sources.twin.evaluation(), frame.stamp_ns)
                )

    def run(self, duration_s: float | None = None, progress: Any = None) -> dict[str, Any]:
        """Play for ``duration_s`` of video (default: to the end of the recording); the run's summary."""
        # a live camera may drop frames the player cannot keep up with: count its time, not frames
        live = self.sources.require_video().clock.live
        frames = int(duration_s * self.options.fps) if duration_s and not live else None
        if frames is None and self.options.loop and not self.options.window:
            raise DvstearError("a looping playback needs a duration (or a window, to quit from)")
        t0 = time.monotonic()
        try:
            stats = self.player.run(
                max_frames=frames, max_video_s=duration_s if duration_s and live else None, progress=progress
            )
        finally:
            self.close()
        doc: dict[str, Any] = {
            "playback": stats.summary(),
            "wall_s": time.monotonic() - t0,
            "speed": self.options.speed,
            "psms": list(self.psms),
            "oracle_calibration": self.oracle,
            "source": self.sources.kind,
        }
        if self.videos:
            doc["videos"] = self.videos
        doc["ghost"] = self.options.ghost
        if self.follow is not None:
            doc["follow"] = self.follow.summary()
        doc["ecm_tracking"] = self.options.ecm_tracking
        if self.compositor.tracker is not None:
            doc["tracking"] = self.compositor.tracker.stats.summary()
        if self.reach:
            doc["rcm_reach"] = {p: reach_summary(v) for p, v in self.reach.items()}
        if self.validation:
            doc["validation"] = {
                p: {
                    "task_mm_mean": float(np.mean([v[p]["task_mm"] for v in self.validation if p in v])),
                    "px_mean": float(np.mean([np.mean(list(v[p]["px"].values())) for v in self.validation if p in v])),
                }
                for p in self.sources.psms
                if any(p in v for v in self.validation)
            }
        doc["robot_timing"] = self.sources.timing()
        return doc

    def close(self) -> None:
        try:
            self.player.close()
        finally:
            self.compositor.release()
