"""What the operator app runs on the engine: playback, recording, and the calibration steps.

Each is a thin :class:`~dvstear.app.engine.Activity` over the library's workflow that the matching
command runs (``dvstear play``, ``dvstear record``, ``dvstear calibrate collect camera|hand-eye|api``):
the same sessions, collectors and fits, stepped by the engine's loop instead of a blocking one, and
the same files written. The methods the UI calls (controls, buttons) are queued to the engine thread
by the UI (:meth:`~dvstear.app.engine.Engine.call`).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dvstear.app.engine import Activity, Engine, Images
from dvstear.app.status import CalibrationStatus, PlaybackStatus, RecordingStatus, TrialStatus
from dvstear.calibration.correction_model import CorrectionModel
from dvstear.camera.model import for_video
from dvstear.errors import DvstearError
from dvstear.sources.base import StereoFrame

log = logging.getLogger(__name__)

__all__ = [
    "HandEyeActivity",
    "IntrinsicsActivity",
    "PlaybackActivity",
    "RecordingActivity",
    "TouchActivity",
    "recording_listing",
]


# --- playback -----------------------------------------------------------------------------------------


class PlaybackActivity(Activity):
    """``dvstear play`` on the engine: a recording's ghosts over the live video, with its controls.

    The recording is read on the worker thread (a long one takes seconds; the video keeps coming),
    then the :class:`~dvstear.playback.session.PlaybackSession` is built on the engine's registration.
    """

    slot = "playback"
    order = 0  # draws first: the others draw over the ghosts

    def __init__(self, recording: str | Path, options: Any = None, validation: bool = False) -> None:
        from dvstear.playback.session import PlaybackOptions

        self.path = Path(recording)
        self.options = options or PlaybackOptions()
        self.options.publish = self.options.window = False  # the engine's outputs show the frames
        self.options.out = None
        self.options.validate = True  # built once; shown on demand (:attr:`validation`)
        self.validation = validation
        #: draw a consensus recording's spread tube
        self.spread = True
        self.session: Any = None
        self._reading: concurrent.futures.Future[Any] | None = None
        self._sources: Any = None
        self.recording: Any = None

    def start(self, engine: Engine) -> None:
        from dvstear.recording.reader import read_recording

        engine.emit("info", f"opening {self.path}")
        self._reading = engine.workers.submit(read_recording, self.path)

    def _build(self, engine: Engine) -> None:
        from dvstear.playback.session import PlaybackSession

        assert self._reading is not None
        self.recording = self._reading.result()
        self._reading = None
        if self.recording.loss():
            engine.emit("warning", f"{self.path.name}: {self.recording.loss()}")
        cal, _, oracle = engine.calibration()
        # a consensus recording: its spread tube is built (shown while :attr:`spread` is on)
        self.options.spread = any(t.endswith("/consensus_spread") for t in self.recording.joints)
        self._sources = engine.branch_sources()
        self.session = PlaybackSession(
            self._sources, self.recording, engine.rig, self.options, calibration=(cal, oracle)
        )
        self.session.show_validation = self.validation
        self.session.show_spread = self.spread
        engine.emit("info", f"playing {self.path.name} ({self.session.traj.duration_ns * 1e-9:.1f} s)")

    def on_frame(self, engine: Engine, frame: StereoFrame, images: Images) -> Images:
        if self.session is None:
            if self._reading is None or not self._reading.done():
                return images
            self._build(engine)
        self.session.show_validation = self.validation
        self.session.show_spread = self.spread
        return self.session.player.process(frame)

    # controls (on the engine thread) -------------------------------------------------------------

    def apply(self, action: str) -> None:
        """One of :data:`~dvstear.playback.controls.ACTIONS` (pause, step, segments, speed...)."""
        self._need().controls.apply(action)

    def set_speed(self, speed: float) -> None:
        s = self._need()
        s.clock.set_speed(float(speed), s.player.last_stamp_ns)

    def seek_fraction(self, fraction: float) -> None:
        s = self._need()
        s.clock.seek_fraction(float(fraction), s.player.last_stamp_ns)

    def seek_segment(self, name: str) -> None:
        from dvstear.playback.session import start_of

        s = self._need()
        stamp = start_of(name, s.traj)
        assert stamp is not None
        s.clock.seek(stamp, s.player.last_stamp_ns)

    def set_loop(self, loop: bool) -> None:
        self._need().clock.loop = bool(loop)

    def set_spread(self, on: bool) -> None:
        self.spread = bool(on)

    def set_style(
        self, hidden: set[str] | None = None, opacity_scale: float | None = None, colors: dict | None = None
    ) -> None:
        """Per-PSM and per-part visibility (``PSM3``, ``PSM1/shaft``), opacity (a factor on the
        defaults), colours (RGB 0-1 per PSM)."""
        from dvstear.render.ghost import GhostStyle

        s = self._need()
        style = dataclasses.replace(s.compositor.style)
        base = GhostStyle()
        if hidden is not None:
            style.hidden = set(hidden)
        if opacity_scale is not None:
            style.opacity = {k: min(1.0, v * float(opacity_scale)) for k, v in base.opacity.items()}
        if colors is not None:
            style.colors = {**style.colors, **{k: tuple(float(c) for c in v) for k, v in colors.items()}}
        s.compositor.set_style(style)

    def _need(self) -> Any:
        if self.session is None:
            raise DvstearError("the playback is still opening its recording")
        return self.session

    def status(self) -> PlaybackStatus:
        s = self.session
        if s is None:
            return {"state": "opening", "path": str(self.path)}
        c, traj = s.clock, s.traj
        now = s.player.last_stamp_ns
        pos = c.position(now) if now else c.start_ns
        dur = max(1, traj.end_ns - traj.start_ns)
        gaps = []
        for g in getattr(self.recording, "gaps", []) or []:
            a, b = g.get("start_ns"), g.get("end_ns")
            if a is not None and b is not None:
                gaps.append(((int(a) - traj.start_ns) / dur, (int(b) - traj.start_ns) / dur))
        st = s.player.stats
        return {
            "state": "paused" if c.paused else "playing",
            "path": str(self.path),
            "position_s": (pos - traj.start_ns) * 1e-9,
            "duration_s": dur * 1e-9,
            "fraction": (pos - traj.start_ns) / dur,
            "speed": c.speed,
            "loop": c.loop,
            "segment": traj.segment_at(pos),
            "segments": [(n, (t - traj.start_ns) / dur) for n, t in traj.segments],
            "gaps": gaps,
            "psms": list(s.psms),
            "ghost": s.options.ghost,
            "spread": s.spread is not None,
            "ecm_tracking": s.options.ecm_tracking,
            "tracked": None if s.compositor.tracker is None else s.compositor.tracker.last,
            "follow": []
            if s.follow is None
            else [
                {"psm": c.psm, "distance_mm": c.distance_mm, "lag_s": c.lag_s}
                for p in s.follow.psms
                if (c := s.follow.cue(p)) is not None
            ],
            "warned": sorted(s.compositor.warned),
            "frames": st.frames,
            "composited": st.composited,
            "without_ecm": st.without_ecm,
            "oracle": s.oracle,
            "validation": self.validation,
        }

    def close(self, engine: Engine) -> None:
        if self._reading is not None:
            self._reading.cancel()
        if self.session is not None:
            self.session.close()
        if self._sources is not None:
            engine.drop_branch(self._sources)


# --- recording ----------------------------------------------------------------------------------------


def recording_listing(mcap: str | Path) -> dict[str, Any]:
    """What the recordings list shows of a recording: read back from the file itself."""
    from dvstear.recording.reader import read_recording

    rec = read_recording(mcap, warn=False)
    meta = rec.metadata
    segs = [str(s.get("name")) for s in rec.segments]
    starts = [int(v[0]) for v in rec.stamps.values() if len(v)]
    ends = [int(v[-1]) for v in rec.stamps.values() if len(v)]
    return {
        "path": str(rec.path),
        "task": (meta.get("task") or {}).get("name") if isinstance(meta.get("task"), dict) else meta.get("task"),
        "duration_s": (max(ends) - min(starts)) * 1e-9 if starts else 0.0,
        "samples": {k: len(v) for k, v in rec.stamps.items() if k.endswith("measured_cp")},
        "gaps": len(rec.gaps),
        "segments": segs,
        "source": meta.get("source"),
        "oracle_calibration": bool(meta.get("oracle_calibration", False)),
        "loss": rec.loss(),
    }


class RecordingActivity(Activity):
    """``dvstear record`` on the engine: started by a quick tap of ``pedal`` (or :meth:`start_now`),
    marked by taps or :meth:`mark`, ended by the end tap or :meth:`stop`; closed cleanly whatever
    ends it (the app closing too)."""

    slot = "recording"

    def __init__(
        self,
        out: str | Path,
        pedal: str | None = "camera",
        duration_s: float = 900.0,
        extra_metadata: dict[str, Any] | None = None,
    ) -> None:
        self.out, self.pedal, self.duration_s = Path(out), pedal, float(duration_s)
        self.extra_metadata = dict(extra_metadata or {})
        self.session: Any = None
        self.state = "starting"
        self.summary: Any = None
        self.listing: dict[str, Any] | None = None
        self.gaps: list[dict[str, Any]] = []
        self.sensor: dict[str, Any] = {}
        self._sources: Any = None
        self._engine: Engine | None = None

    def start(self, engine: Engine) -> None:
        from dvstear.recording.session import RecordingSession

        self._engine = engine
        cal, T_right, oracle = engine.calibration()
        self._sources = engine.branch_sources()
        self.session = RecordingSession(
            self._sources,
            cal,
            self.out,
            duration_s=self.duration_s,
            c_T_ck_right=T_right,
            pedal_control=self.pedal,
            on_event=self._event,
            extra_metadata={"oracle_calibration": oracle, "recorded_with": "dvstear app", **self.extra_metadata},
        )
        if self.pedal:
            self.state = "waiting"
            engine.emit("recording", f"waiting for a quick tap of the {self.pedal} pedal to start {self.out.name}")
        else:
            self.start_now()

    def _event(self, e: Any) -> None:
        if e.kind == "gap":
            self.gaps.append(dict(e.data))
        elif e.kind == "sensor":
            self.sensor = {"connected": bool(e.data.get("connected")), "message": e.message}
        if self._engine is not None and e.kind in ("started", "segment", "gap", "sensor", "closed"):
            self._engine.emit("gap" if e.kind == "gap" else "recording", e.message, **e.data)

    def start_now(self) -> None:
        if self.state not in ("waiting", "starting"):
            return
        assert self._engine is not None
        self.session.open(self._engine.now_ns)
        self.state = "recording"

    def mark(self) -> str | None:
        return self.session.mark() if self.state == "recording" else None

    def stop(self) -> None:
        if self.state == "waiting":
            self.state = "cancelled"
            self.finished = True
        elif self.state == "recording":
            self.session.stop_requested = True

    def tick(self, engine: Engine) -> None:
        if self.state == "waiting":
            start = self.session.poll_start(timeout_s=0.0)
            if start is not None:
                self.session.open(start)
                self.state = "recording"
        elif self.state == "recording":
            self.session.step(timeout_s=0.0)
            if self.session.done:
                self._finish(engine)

    def _finish(self, engine: Engine) -> None:
        self.summary = self.session.close()
        self.state = "closed"
        self.finished = True
        try:
            self.listing = recording_listing(self.summary.mcap)
        except DvstearError as exc:
            engine.emit("error", f"the recording does not read back: {exc}")
        s = self.summary
        engine.emit(
            "recording",
            f"wrote {s.mcap}: {(s.end_ns - s.start_ns) * 1e-9:.1f} s, {len(s.gaps)} gaps",
            closed=True,
            listing=self.listing,
        )

    def status(self) -> RecordingStatus:
        s = self.session
        doc: RecordingStatus = {"state": self.state, "path": str(self.out), "gaps": len(self.gaps), "pedal": self.pedal}
        if s is not None and s.recorder is not None and self._engine is not None:
            rec = s.recorder
            end = s.end_ns if self.state == "closed" else self._engine.now_ns
            doc.update(
                {
                    "elapsed_s": (end - s.start_ns) * 1e-9,
                    "samples": dict(rec.stats.samples),
                    "segments": list(rec.segment_names[: rec.segments_marked]),
                    "last_gap": self.gaps[-1] if self.gaps else None,
                }
            )
            sensor = s._sensor
            if sensor is not None:
                doc["sensor"] = {"connected": bool(sensor.connected), "contact": bool(getattr(sensor, "state", 0))}
        if self.sensor:
            doc.setdefault("sensor", self.sensor)
        if self.listing is not None:
            doc["listing"] = self.listing
        return doc

    def close(self, engine: Engine) -> None:
        try:
            if self.state == "recording":
                self._finish(engine)  # the app closing, or another recording: complete on disk
        finally:
            if self._sources is not None:
                engine.drop_branch(self._sources)


# --- calibration ------------------------------------------------------------------------------------


class _FitMixin:
    """A fit on the worker thread; its outcome (or error) when done."""

    fit_future: concurrent.futures.Future[Any] | None = None
    outcome: Any = None
    error: str | None = None

    _sources: Any = None  # a branch of the robot stream, dropped at the close

    def _fit(self, engine: Engine, fn: Any, *args: Any) -> None:
        self.fit_future = engine.workers.submit(fn, *args)

    def waiting_on(self) -> concurrent.futures.Future[Any] | None:
        return self.fit_future

    @staticmethod
    def _bind_robot(engine: Engine, rig: Any, tools: dict[str, str] | None = None) -> None:
        """The rig records the robot it is calibrated on; a rig of another robot is refused here,
        before anything is collected (:meth:`~dvstear.calibration.rig.Rig.bind_robot`)."""
        assert engine.sources is not None
        rig.bind_robot(engine.sources.robot.serials, tools)

    def _verdict(self, doc: CalibrationStatus) -> CalibrationStatus:
        """``doc`` with the verdict of the fit (or of its error)."""
        if self.outcome is not None:
            doc.update({"verdict": self.outcome.verdict.text(), "good": self.outcome.verdict.good})
        if self.error:
            doc.update({"verdict": f"redo: {self.error}", "good": False})
        return doc

    def close(self, engine: Engine) -> None:
        if self._sources is not None:
            engine.drop_branch(self._sources)

    def _fit_done(self, engine: Engine, name: str) -> bool:
        f = self.fit_future
        if f is None or not f.done():
            return False
        self.fit_future = None
        self.state = "done"
        try:
            self.outcome = f.result()
        except Exception as exc:
            self.error = str(exc)
            engine.emit("verdict", f"{name}: redo: {exc}", good=False, step=name, status=self.status())  # type: ignore[attr-defined]
            return True
        v = self.outcome.verdict
        engine.emit(
            "verdict",
            f"{name}: {v.text()}",
            good=v.good,
            step=name,
            reasons=list(v.reasons),
            status=self.status(),  # type: ignore[attr-defined]
        )
        return True


class IntrinsicsActivity(_FitMixin, Activity):
    """``calibrate collect camera``: board views from the live video (the twin: a board held in view),
    coverage shown; then both cameras and the stereo pose fitted into the rig."""

    slot = "calibration"

    def __init__(
        self, rig: Any, board: Any = None, views: int = 20, min_motion_px: float = 30.0, seed: int = 0
    ) -> None:
        from dvstear.calibration.collect import BoardViewCollector
        from dvstear.calibration.intrinsics import Board

        self.rig = rig
        self.board = board or Board("checkerboard", 9, 6, 0.003)
        self.collector = BoardViewCollector(self.board, views, min_motion_px)
        self.seed = seed
        self.state = "collecting"
        self._last_view: Any = None

    def start(self, engine: Engine) -> None:
        assert engine.sources is not None
        self._bind_robot(engine, self.rig)
        for slot in list(engine.activities):  # a calibration step runs alone (no ghosts over the board)
            engine.remove(slot)
        if engine.sources.twin is not None:
            from dvstear.sim.calibration_script import board_video

            b = self.board
            video = board_video(
                engine.sources.twin,
                engine.sources.robot.clock,
                b.columns,
                b.rows,
                b.square_m,
                self.collector.wanted,
                seed=self.seed,
            )
            video.start()
            engine.video_override = video
            engine.emit("info", "the twin's assistant holds a checkerboard in front of the endoscope")

    def on_frame(self, engine: Engine, frame: StereoFrame, images: Images) -> Images:
        if self.state == "collecting":
            view = self.collector.feed(frame)
            if view is not None:
                self._last_view = view
            if self.collector.done or (engine.video_override is not None and engine.video_override.exhausted):
                self._finish(engine)
        left = images[0] if frame.owned else images[0].copy()
        _draw_coverage(left, self.collector.cells[0], self.collector.grid)
        if self._last_view is not None:
            pts = self._last_view.image_points.reshape(-1, 1, 2).astype(np.float32)
            cv2.drawChessboardCorners(left, (self.board.columns, self.board.rows), pts, True)
        return left, images[1]

    def finish_now(self, engine: Engine) -> None:
        if self.state == "collecting":
            self._finish(engine)

    def _finish(self, engine: Engine) -> None:
        from dvstear.calibration.workflow import intrinsics_from_views

        c = self.collector
        self.state = "fitting"
        if engine.video_override is not None:
            engine.video_override.stop()
            engine.video_override = None
        if c.size is None:
            raise DvstearError("no video frame came: is the camera on?")
        self._fit(
            engine,
            intrinsics_from_views,
            self.rig,
            list(c.left),
            list(c.right),
            c.size,
            f"app ({engine.kind})",
            c.coverage,
        )

    def tick(self, engine: Engine) -> None:
        if self.state == "fitting" and self._fit_done(engine, "camera intrinsics"):
            self.state = "done"
            self.finished = True

    def status(self) -> CalibrationStatus:
        c = self.collector
        doc: CalibrationStatus = {
            "step": "intrinsics",
            "state": self.state,
            "views": len(c.left),
            "wanted": c.wanted,
            "coverage": c.coverage,
            "frames": c.frames,
        }
        if self.outcome is not None:
            st = self.outcome.stereo
            doc.update(
                {
                    "rms_px": [st.left.rms_px, st.right.rms_px],
                    "stereo_rms_px": st.rms_px,
                    "baseline_mm": st.baseline_m * 1e3,
                }
            )
        return self._verdict(doc)

    def close(self, engine: Engine) -> None:
        if engine.video_override is not None:
            engine.video_override.stop()
            engine.video_override = None


def _draw_coverage(img: np.ndarray, cells: np.ndarray, grid: tuple[int, int]) -> None:
    """Cells the board's corners have covered, tinted green (the rest as they are), and the grid."""
    h, w = img.shape[:2]
    gw, gh = grid
    for r in range(gh):
        for c in range(gw):
            x0, x1, y0, y1 = c * w // gw, (c + 1) * w // gw, r * h // gh, (r + 1) * h // gh
            if cells[r, c] > 0:
                roi = img[y0:y1, x0:x1]
                roi[..., 1] = np.minimum(255, roi[..., 1].astype(np.int16) + 60).astype(np.uint8)
            cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), (90, 90, 90), 1)


class HandEyeActivity(_FitMixin, Activity):
    """``calibrate collect hand-eye``: still ECM poses registered from the video (the twin's operator
    moves the ECM through them), the motion set's conditioning shown; then the survey and both eyes'
    hand-eye into the rig, with the held-out error."""

    slot = "calibration"

    def __init__(
        self, rig: Any, poses: int = 31, test_poses: int = 10, survey: bool = True, frames_per_pose: int | None = None
    ) -> None:
        self.rig, self.n_fit, self.n_test, self.survey = rig, int(poses), int(test_poses), survey
        self.frames_per_pose = frames_per_pose
        self.collector: Any = None
        self.state = "collecting"
        self._sources: Any = None
        self.deadline_ns: int | None = None

    def start(self, engine: Engine) -> None:
        from dvstear.calibration.collect import HandEyeCollector

        if engine.kind == "sim":
            from dvstear.sim.calibration_script import tour_end_s, twin_ecm_tour

            cfg = engine.config
            n = self.n_fit + self.n_test
            engine.reopen(ecm_moves=twin_ecm_tour(cfg.setup, cfg.seed, n))
            assert engine.sources is not None and engine.sources.twin is not None
            # the tour's end: then the poses registered by then are fitted
            self.deadline_ns = engine.sources.twin.epoch_ns + int(tour_end_s(n) * 1e9)
            engine.emit(
                "info", "the twin's operator moves the ECM through still poses (camera pedal held while moving)"
            )
        assert engine.sources is not None and engine.sources.task is not None
        self._bind_robot(engine, self.rig)
        cams = (self.rig.camera("left"), self.rig.camera("right"))
        extra = {} if self.frames_per_pose is None else {"frames_per_pose": self.frames_per_pose}
        self.collector = HandEyeCollector(
            engine.sources.task, cams, self.n_fit + self.n_test, lc_T_rc=self.rig.stereo_or_none(), **extra
        )
        self._sources = engine.branch_sources()

    def tick(self, engine: Engine) -> None:
        if self.state == "collecting":
            self.collector.feed_robot(self._sources.robot.read(timeout_s=0.0))
            if self.deadline_ns is not None and engine.now_ns > self.deadline_ns:
                engine.emit("warning", f"the twin's tour ended with {len(self.collector.samples)} poses registered")
                self.finish_now(engine)
        elif self.state == "fitting" and self._fit_done(engine, "hand-eye"):
            self.state = "done"
            self.finished = True

    def on_frame(self, engine: Engine, frame: StereoFrame, images: Images) -> Images:
        if self.state != "collecting":
            return images
        sample = self.collector.feed_frame(frame)
        if sample is not None:
            engine.emit("info", f"hand-eye pose {len(self.collector.samples)}/{self.collector.wanted} registered")
        if self.collector.done:
            self.finish_now(engine)
        return images

    def finish_now(self, engine: Engine) -> None:
        from dvstear.calibration.workflow import hand_eye_from_samples

        if self.state != "collecting":
            return
        assert engine.sources is not None
        self.state = "fitting"
        n_fit = min(self.n_fit, max(3, len(self.collector.samples) - 2))
        self._fit(
            engine,
            hand_eye_from_samples,
            self.rig,
            list(self.collector.samples),
            engine.sources.task,
            n_fit,
            f"app ({engine.kind})",
            self.survey,
        )

    def status(self) -> CalibrationStatus:
        c = self.collector
        doc: CalibrationStatus = {"step": "hand-eye", "state": self.state}
        if c is not None:
            doc.update(
                {
                    "poses": len(c.samples),
                    "wanted": c.wanted,
                    "fit_poses": self.n_fit,
                    "spread": c.spread,
                    "advice": c.advice,
                    "failed": c.failed,
                    "phase": c.state if not c.ready else "capturing",
                }
            )
        if self.outcome is not None:
            doc.update(
                {
                    "heldout": {
                        eye: {"mm": float(f.heldout_mm.mean()), "deg": float(f.heldout_deg.mean())}
                        for eye, f in self.outcome.fits.items()
                        if f.heldout_mm.size
                    }
                }
            )
        return self._verdict(doc)


class TouchActivity(_FitMixin, Activity):
    """``calibrate collect api``: the task registered, the next fiducial highlighted in the live view, a
    quick camera-pedal tap per touch; then both corrections into the rig with the held-out error."""

    slot = "calibration"

    def __init__(self, rig: Any, psm: str, fiducials: list[str] | None = None, n_fit: int = 8) -> None:
        self.rig, self.psm, self.names, self.n_fit = rig, psm, fiducials, int(n_fit)
        self.collector: Any = None
        self.state = "registering"
        self.task: Any = None
        self.registration: Any = None
        self.cams: Any = None
        self._sources: Any = None

    def start(self, engine: Engine) -> None:
        from dvstear.calibration.collect import TouchCollector, register_now
        from dvstear.calibration.kinematic_correction import API_TOUCHES, spread_order
        from dvstear.kinematics.correction import touch_rolls

        assert engine.sources is not None and engine.sources.task is not None
        names = self.names or spread_order(engine.sources.task.fiducials)[:API_TOUCHES]
        self.names = list(names)
        if engine.kind == "sim":
            engine.reopen(script=("touch", self.psm, tuple(self.names)))
            engine.emit("info", f"the twin's operator touches {len(self.names)} fiducials with {self.psm}")
        assert engine.sources is not None and engine.sources.task is not None
        tool = engine.sources.tools.get(self.psm)
        self._bind_robot(engine, self.rig, {self.psm: tool} if tool else None)
        self.task = self.rig.as_built(engine.sources.task)
        self._sources = engine.branch_sources()  # from now on every touch is seen
        self.cams = (self.rig.camera("left"), self.rig.camera("right"))
        reg = register_now(engine.video, self.task, self.cams, frames=10, lc_T_rc=self.rig.stereo_or_none())
        self.registration = reg[:2]
        rolls = np.degrees(touch_rolls(len(self.names)))  # the protocol turns the instrument between touches
        self.collector = TouchCollector(
            self.psm,
            self.names,
            prompt=lambda n, i, k: engine.emit(
                "info", f"{i}/{k}: touch {n} with {self.psm}, roll {rolls[i - 1]:+.0f} deg from your usual grip"
            ),
        )
        self.state = "touching"

    def tick(self, engine: Engine) -> None:
        if self.state == "touching":
            self.collector.feed(self._sources.robot.read(timeout_s=0.0))
            if self.collector.done:
                self.finish_now(engine)
        elif self.state == "fitting" and self._fit_done(engine, f"API correction {self.psm}"):
            self.state = "done"
            self.finished = True

    def accept(self) -> None:
        """A touch accepted from the UI (a key instead of the pedal)."""
        if self.state == "touching":
            self.collector.accept()

    def on_frame(self, engine: Engine, frame: StereoFrame, images: Images) -> Images:
        if self.state != "touching" or self.collector.current is None:
            return images
        left = images[0] if frame.owned else images[0].copy()
        cam = for_video(self.cams, (left.shape[1], left.shape[0]))[0]
        c_T_s = self.registration[0].c_T_s
        for name, p in self.task.fiducials.items():
            uv = cam.project_from(c_T_s, np.asarray(p, dtype=np.float64).reshape(1, 3))[0]
            if not np.all(np.isfinite(uv)):
                continue
            x, y = round(float(uv[0])), round(float(uv[1]))
            if name == self.collector.current:
                cv2.circle(left, (x, y), 14, (255, 220, 0), 3, cv2.LINE_AA)
                cv2.putText(left, name, (x + 16, y - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 220, 0), 2, cv2.LINE_AA)
            elif name in [s.fiducial for s in self.collector.samples]:
                cv2.circle(left, (x, y), 5, (0, 200, 0), -1, cv2.LINE_AA)
        return left, images[1]

    def finish_now(self, engine: Engine) -> None:
        from dvstear.calibration.workflow import corrections_from_touches

        if self.state != "touching":
            return
        assert engine.sources is not None
        self.state = "fitting"
        tool = engine.sources.tools.get(self.psm, "LARGE_NEEDLE_DRIVER:420006[1]")
        self._fit(
            engine,
            corrections_from_touches,
            self.rig,
            self.psm,
            tool,
            list(self.collector.samples),
            list(self.collector.joint_stream),
            self.task,
            self.registration,
            self.n_fit,
            f"app touches ({engine.kind})",
        )

    def status(self) -> CalibrationStatus:
        doc: CalibrationStatus = {"step": f"api {self.psm}", "state": self.state, "psm": self.psm}
        c = self.collector
        if c is not None:
            doc.update(
                {"touched": len(c.samples), "wanted": len(c.fiducials), "next": c.current, "fit_touches": self.n_fit}
            )
        if self.outcome is not None:
            fit = self.outcome.fit
            doc.update(
                {
                    "heldout_mm": {e: {str(m): fit.heldout_mm(m, e) for m in CorrectionModel} for e in fit.eyes},
                    "fit_mm": {e: float(np.mean(fit.rigid[e].fit_residual_mm)) for e in fit.rigid},
                    "model": self.outcome.model,
                }
            )
        return self._verdict(doc)


# --- the study ------------------------------------------------------------------------------------------


class TrialActivity(Activity):
    """``dvstear study next`` for a trial, on the engine: a :class:`~dvstear.study.runner.Trial` (the
    schedule's AR shown or hidden by group and phase, started and ended by the camera pedal). On the
    twin, the study's simulated participant stands in (the twin set up for the step's task)."""

    slot = "trial"
    order = 0  # an AR trial's ghosts first

    def __init__(self, study: Any, participant: str, max_duration_s: float = 900.0, speed: float = 1.0) -> None:
        self.study, self.participant = study, participant
        self.max_duration_s, self.speed = float(max_duration_s), float(speed)
        self.trial: Any = None
        self.result: Any = None
        self.outcome: dict[str, Any] = {}

    def start(self, engine: Engine) -> None:
        from dvstear.study.runner import Trial, TrialOptions, calibrate_with
        from dvstear.study.simulate import twin_participant

        nxt = self.study.next_step(self.participant)
        if nxt is None or nxt[0].kind != "trial":
            raise DvstearError(f"{self.participant}'s next step is not a trial")
        step, attempt = nxt
        if engine.kind == "sim":
            engine.reopen(
                task=step.task, seed=self.study.seed, **twin_participant(self.study, self.participant, step, attempt)
            )
        assert engine.sources is not None
        if engine.sources.task is not None and engine.sources.task.name != step.task:
            raise DvstearError(f"the console is set up for {engine.sources.task.name}; {step.key} is {step.task}")
        oracle = engine.rig is None
        if oracle and not engine.oracle:
            raise DvstearError("no rig: calibrate one in the wizard (or give --rig)")

        def event(e: Any) -> None:
            if e.kind in ("waiting", "started", "segment", "gap", "sensor", "closed"):
                engine.emit("gap" if e.kind == "gap" else "recording", e.message, **e.data)

        opts = TrialOptions(
            pedal="camera", max_duration_s=self.max_duration_s, show_ar="caller", speed=self.speed, on_event=event
        )
        self._sources = engine.branch_sources()
        self.trial = Trial(
            self.study, self.participant, self._sources, calibrate_with(engine.rig), opts, rig=engine.rig, oracle=oracle
        )
        self.trial.begin()
        engine.emit(
            "info",
            f"{self.participant}: {step.key}"
            + (" with the expert's ghosts" if step.ar else " (no AR)")
            + f" -> {self.trial.name}",
        )

    def tick(self, engine: Engine) -> None:
        if self.trial is None or self.finished:
            return
        self.trial.step_once(play=False)
        if self.trial.done:
            self._end(engine)

    def on_frame(self, engine: Engine, frame: StereoFrame, images: Images) -> Images:
        if self.trial is None or self.trial.playback is None or self.trial.state == "closed":
            return images
        return self.trial.playback.player.process(frame)

    def interrupt(self, reason: str = "stopped by the coordinator") -> None:
        if self.trial is not None and self.trial.state != "closed":
            self.trial.interrupt(reason)
            self.finished = True

    def _end(self, engine: Engine) -> None:
        self.result = self.trial.end()
        self.finished = True
        r = self.result
        assert engine.sources is not None
        twin = engine.sources.twin
        self.outcome = dict(twin.run.outcome) if twin is not None else {}
        entered = False
        if twin is not None:
            from dvstear.study.simulate import enter_twin_success

            entered = enter_twin_success(self.study, self.participant, r, self.outcome)
        engine.emit(
            "trial",
            f"{r.name}: {r.status}, {r.duration_s:.1f} s, {r.gaps} gaps",
            name=r.name,
            status=r.status,
            task=r.step.task,
            success_entered=entered,
        )

    def status(self) -> TrialStatus:
        t = self.trial
        if t is None:
            return {"state": "starting", "participant": self.participant}
        doc: TrialStatus = {
            "state": t.state,
            "participant": self.participant,
            "step": t.step.key,
            "ar": t.step.ar,
            "ar_shown": t.ar_shown,
            "name": t.name,
        }
        s = t.session
        if s is not None and s.recorder is not None:
            doc["elapsed_s"] = ((s.end_ns if t.state == "closed" else s.robot.clock.now_ns()) - s.start_ns) * 1e-9
            doc["segments"] = list(s.recorder.segment_names[: s.recorder.segments_marked])
        if self.result is not None:
            doc["status"] = self.result.status
        return doc

    def close(self, engine: Engine) -> None:
        try:
            if self.trial is not None and self.trial.state != "closed":
                if self.result is None and self.trial.state in ("waiting", "recording") and not self.finished:
                    self.trial.interrupt("the operator app was closed")
                self._end(engine)
        finally:
            if getattr(self, "_sources", None) is not None:
                engine.drop_branch(self._sources)
