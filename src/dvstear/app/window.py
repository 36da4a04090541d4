"""The operator app's window: the live stereo view, the status, and a screen per job.

Nothing here computes: every button queues a call to the engine (:meth:`Engine.call`), and a timer
shows the engine's latest :class:`~dvstear.app.engine.Snapshot` and events. So the window never
waits on a fit, a registration or a recording being opened, and its event loop's latency is
measured all the time (:class:`~dvstear.app.widgets.LatencyProbe`, in the status bar).
"""

from __future__ import annotations

import datetime
import logging
import math
from pathlib import Path
from typing import Any

from PySide6 import QtCore, QtGui, QtWidgets

from dvstear.app.engine import Engine, EngineEvent
from dvstear.app.tab import Tab as _Tab
from dvstear.app.widgets import EyeWindow, LatencyProbe, StereoView, Timeline
from dvstear.calibration.handeye import axis_spread_condition
from dvstear.calibration.kinematic_correction import API_TOUCHES

log = logging.getLogger(__name__)

__all__ = ["MainWindow"]

SPEEDS = ("0.25", "0.5", "0.75", "1", "1.25", "1.5", "2")
PARTS = ("shaft", "body", "jaw_left", "jaw_right")


def _fmt_s(s: float) -> str:
    m, sec = divmod(max(0.0, s), 60)
    return f"{int(m):02d}:{sec:04.1f}"


# --- recording ----------------------------------------------------------------------------------------


class RecordingTab(_Tab):
    def __init__(self, win: MainWindow) -> None:
        super().__init__(win)
        lay = QtWidgets.QHBoxLayout(self)
        form = QtWidgets.QFormLayout()
        from dvstear.tasks.definition import BUILTIN_TASKS

        self.task = QtWidgets.QComboBox()
        self.task.addItems(list(BUILTIN_TASKS))
        self.task.setToolTip("the task at the console (the twin sets it up; a robot's registration uses it)")
        self.task.activated.connect(lambda _i: self._set_task(self.task.currentText()))
        self.folder = QtWidgets.QLineEdit(str(win.recordings_dir))
        self.name = QtWidgets.QLineEdit("")
        self.name.setPlaceholderText("task_YYYYmmdd_HHMMSS")
        self.pedal = QtWidgets.QComboBox()
        self.pedal.addItems(["camera pedal", "clutch pedal", "buttons only"])
        self.duration = QtWidgets.QDoubleSpinBox()
        self.duration.setRange(1, 7200)
        self.duration.setValue(900)
        self.duration.setSuffix(" s max")
        form.addRow("task", self.task)
        form.addRow("folder", self.folder)
        form.addRow("name", self.name)
        form.addRow("start/stop by", self.pedal)
        form.addRow("longest", self.duration)
        buttons = QtWidgets.QHBoxLayout()
        self.arm = QtWidgets.QPushButton("Record")
        self.arm.setToolTip("a new recording: it starts at the pedal's quick tap (or now, with buttons only)")
        self.start_now = QtWidgets.QPushButton("Start now")
        self.mark = QtWidgets.QPushButton("Mark")
        self.stop = QtWidgets.QPushButton("Stop")
        for b in (self.arm, self.start_now, self.mark, self.stop):
            buttons.addWidget(b)
        self.arm.clicked.connect(self._arm)
        self.start_now.clicked.connect(lambda: self.act("recording", "start_now"))
        self.mark.clicked.connect(lambda: self.act("recording", "mark"))
        self.stop.clicked.connect(lambda: self.act("recording", "stop"))
        left = QtWidgets.QVBoxLayout()
        left.addLayout(form)
        left.addLayout(buttons)
        self.clock = QtWidgets.QLabel("--:--.-")
        f = self.clock.font()
        f.setPointSize(22)
        f.setBold(True)
        self.clock.setFont(f)
        self.state = QtWidgets.QLabel("idle")
        self.samples = QtWidgets.QLabel("")
        left.addWidget(self.clock)
        left.addWidget(self.state)
        left.addWidget(self.samples)
        left.addStretch(1)
        lay.addLayout(left, 2)
        right = QtWidgets.QVBoxLayout()
        right.addWidget(QtWidgets.QLabel("gaps in this recording"))
        self.gaps = QtWidgets.QListWidget()
        self.gaps.setMaximumHeight(80)
        right.addWidget(self.gaps)
        right.addWidget(QtWidgets.QLabel("recordings"))
        self.table = QtWidgets.QTableWidget(0, 7)
        self.table.setHorizontalHeaderLabels(["file", "task", "duration", "samples", "gaps", "segments", "calibration"])
        self.table.horizontalHeader().setStretchLastSection(True)
        self.table.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectionBehavior.SelectRows)
        right.addWidget(self.table)
        lay.addLayout(right, 3)
        self.listings: list[dict[str, Any]] = []

    def _set_task(self, task: str) -> None:
        self.engine.call(lambda: self.engine.set_task(task))

    def _arm(self) -> None:
        from dvstear.app.activities import RecordingActivity

        task = self.task.currentText() or "task"
        name = self.name.text().strip() or f"{task}_{datetime.datetime.now():%Y%m%d_%H%M%S}"
        out = Path(self.folder.text()) / name
        pedal = {0: "camera", 1: "clutch", 2: None}[self.pedal.currentIndex()]
        duration = self.duration.value()
        self.gaps.clear()
        self.name.clear()
        self.engine.call(lambda: self.engine.add(RecordingActivity(out, pedal=pedal, duration_s=duration)))

    def update_status(self, status: dict[str, Any]) -> None:
        task = status.get("task")
        if task and not self.task.view().isVisible() and self.task.currentText() != task:
            if self.task.findText(task) < 0:
                self.task.addItem(task)
            self.task.setCurrentText(task)
        rec = status["activities"].get("recording")
        if rec is None:
            self.state.setText("idle: Record arms a new recording")
            return
        st = rec["state"]
        pedal = rec.get("pedal")
        self.state.setText(
            {
                "waiting": f"waiting for a quick tap of the {pedal} pedal to start",
                "recording": "recording" + (f" (tap the {pedal} pedal to mark; its end tap stops)" if pedal else ""),
                "closed": "closed",
            }.get(st, st)
        )
        self.clock.setText(_fmt_s(rec.get("elapsed_s", 0.0)) if st != "waiting" else "--:--.-")
        samples = rec.get("samples") or {}
        sensor = rec.get("sensor")
        sensor_txt = ""
        if sensor is not None:
            sensor_txt = "; collision sensor " + ("connected" if sensor.get("connected") else "NOT answering")
        segs = ", ".join(rec.get("segments") or [])
        self.samples.setText(
            ", ".join(f"{k.strip('/').split('/')[0]} {v}" for k, v in samples.items())
            + (f"; segments: {segs}" if segs else "")
            + f"; gaps {rec.get('gaps', 0)}"
            + sensor_txt
        )

    def on_event(self, event: EngineEvent) -> None:
        if event.kind == "gap":
            item = QtWidgets.QListWidgetItem(event.message)
            item.setForeground(QtGui.QColor(220, 60, 60))
            self.gaps.addItem(item)
            self.gaps.scrollToBottom()
        elif event.kind == "recording" and event.data.get("closed"):
            listing = event.data.get("listing")
            if listing:
                self.add_listing(listing)

    def add_listing(self, d: dict[str, Any]) -> None:
        self.listings.append(d)
        r = self.table.rowCount()
        self.table.insertRow(r)
        samples = d.get("samples") or {}
        values = [
            Path(d["path"]).name,
            str(d.get("task") or ""),
            f"{d.get('duration_s', 0):.1f} s",
            ", ".join(f"{k.strip('/').split('/')[0]} {v}" for k, v in samples.items()),
            str(d.get("gaps", 0)),
            ", ".join(d.get("segments") or []),
            "oracle (twin's truth)" if d.get("oracle_calibration") else "rig",
        ]
        for c, v in enumerate(values):
            item = QtWidgets.QTableWidgetItem(v)
            item.setToolTip(d["path"])
            self.table.setItem(r, c, item)
        self.win.playback.add_recording(d["path"])


# --- playback -----------------------------------------------------------------------------------------


class PlaybackTab(_Tab):
    def __init__(self, win: MainWindow) -> None:
        super().__init__(win)
        lay = QtWidgets.QVBoxLayout(self)
        top = QtWidgets.QHBoxLayout()
        self.recording = QtWidgets.QComboBox()
        self.recording.setEditable(True)
        self.recording.setMinimumWidth(380)
        browse = QtWidgets.QPushButton("Browse...")
        browse.clicked.connect(self._browse)
        self.play = QtWidgets.QPushButton("Play")
        self.play.clicked.connect(self._play)
        self.stop = QtWidgets.QPushButton("Stop")
        self.stop.clicked.connect(lambda: self.engine.call(lambda: self.engine.remove("playback")))
        self.ghost = QtWidgets.QComboBox()
        self.ghost.addItems(["expert", "rcm"])
        self.ghost.setToolTip(
            "expert: the recorded instrument as it was (the paper's ghost)\n"
            "rcm: the expert's tool pose held by this robot's own arm, its shaft through this PSM's remote "
            "centre of motion (orange where this arm cannot hold the pose); applies from the next Play"
        )
        top.addWidget(QtWidgets.QLabel("recording"))
        top.addWidget(self.recording, 1)
        self.tracking = QtWidgets.QComboBox()
        self.tracking.addItems(["kinematic", "visual", "fused"])
        self.tracking.setToolTip(
            "where the task is seen from as the endoscope moves: kinematic (the ECM's kinematics, the paper's), "
            "visual (the markers in view), fused (the kinematics corrected by the markers); from the next Play"
        )
        top.addWidget(QtWidgets.QLabel("ghost"))
        top.addWidget(self.ghost)
        top.addWidget(QtWidgets.QLabel("ECM"))
        top.addWidget(self.tracking)
        for w in (browse, self.play, self.stop):
            top.addWidget(w)
        lay.addLayout(top)
        ctl = QtWidgets.QHBoxLayout()
        self.buttons: dict[str, QtWidgets.QPushButton] = {}
        for label, action, tip in (
            ("|<", "restart", "from the start"),
            ("<<", "previous_segment", "the previous segment"),
            ("<", "step_back", "one step back (pauses)"),
            ("Pause", "toggle_pause", "pause or resume"),
            (">", "step_forward", "one step forward (pauses)"),
            (">>", "next_segment", "the next segment"),
        ):
            b = QtWidgets.QPushButton(label)
            b.setToolTip(tip)
            b.clicked.connect(lambda _=False, a=action: self.act("playback", "apply", a))
            self.buttons[action] = b
            ctl.addWidget(b)
        self.speed = QtWidgets.QComboBox()
        self.speed.addItems([f"{s}x" for s in SPEEDS])
        self.speed.setCurrentIndex(3)
        self.speed.currentIndexChanged.connect(lambda i: self.act("playback", "set_speed", float(SPEEDS[i])))
        self.loop = QtWidgets.QCheckBox("loop")
        self.loop.toggled.connect(lambda on: self.act("playback", "set_loop", on))
        self.segment = QtWidgets.QComboBox()
        self.segment.setMinimumWidth(100)
        go = QtWidgets.QPushButton("Start at")
        go.setToolTip("the ghosts start at the chosen segment")
        go.clicked.connect(lambda: self.act("playback", "seek_segment", self.segment.currentText()))
        ctl.addWidget(QtWidgets.QLabel("speed"))
        ctl.addWidget(self.speed)
        ctl.addWidget(self.loop)
        ctl.addStretch(1)
        ctl.addWidget(go)
        ctl.addWidget(self.segment)
        lay.addLayout(ctl)
        self.timeline = Timeline()
        self.timeline.seek.connect(lambda f: self.act("playback", "seek_fraction", f))
        lay.addWidget(self.timeline)
        look = QtWidgets.QHBoxLayout()
        self.psm_boxes: dict[str, QtWidgets.QCheckBox] = {}
        for psm in ("PSM1", "PSM3"):
            cb = QtWidgets.QCheckBox(psm)
            cb.setChecked(True)
            cb.toggled.connect(self._style)
            self.psm_boxes[psm] = cb
            look.addWidget(cb)
            col = QtWidgets.QPushButton("colour")
            col.clicked.connect(lambda _=False, p=psm: self._colour(p))
            look.addWidget(col)
        look.addSpacing(16)
        self.part_boxes: dict[str, QtWidgets.QCheckBox] = {}
        for part in PARTS:
            cb = QtWidgets.QCheckBox(part.replace("_", " "))
            cb.setChecked(True)
            cb.toggled.connect(self._style)
            self.part_boxes[part] = cb
            look.addWidget(cb)
        look.addSpacing(16)
        self.spread = QtWidgets.QCheckBox("spread tube")
        self.spread.setChecked(True)
        self.spread.setToolTip("a consensus recording: how far its demonstrations spread, as a tube along the tips")
        self.spread.toggled.connect(lambda on: self.act("playback", "set_spread", on))
        look.addWidget(self.spread)
        look.addSpacing(16)
        look.addWidget(QtWidgets.QLabel("opacity"))
        self.opacity = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
        self.opacity.setRange(10, 250)
        self.opacity.setValue(100)
        self.opacity.setMaximumWidth(160)
        self.opacity.valueChanged.connect(self._style)
        look.addWidget(self.opacity)
        look.addStretch(1)
        lay.addLayout(look)
        self.info = QtWidgets.QLabel("nothing playing")
        self.busy = QtWidgets.QProgressBar()
        self.busy.setRange(0, 0)  # busy: the recording is being read (on a worker thread)
        self.busy.setMaximumWidth(200)
        self.busy.setVisible(False)
        row = QtWidgets.QHBoxLayout()
        row.addWidget(self.info, 1)
        row.addWidget(self.busy)
        lay.addLayout(row)
        lay.addStretch(1)
        self._segments_of: str | None = None
        self._colors: dict[str, tuple[float, float, float]] = {}

    def add_recording(self, path: str) -> None:
        if self.recording.findText(path) < 0:
            self.recording.addItem(path)
        self.recording.setCurrentText(path)

    def _browse(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self, "A recording to play", str(self.win.recordings_dir), "Recordings (*.mcap)"
        )
        if path:
            self.add_recording(path)

    def _play(self) -> None:
        path = self.recording.currentText().strip()
        if path:
            self.start(path)

    def start(self, path: str) -> None:
        from dvstear.app.activities import PlaybackActivity
        from dvstear.playback.session import PlaybackOptions

        opts = PlaybackOptions(
            speed=float(SPEEDS[self.speed.currentIndex()]),
            loop=self.loop.isChecked(),
            ghost=self.ghost.currentText(),
            ecm_tracking=self.tracking.currentText(),
        )
        validation = self.win.validation.isChecked()
        self._segments_of = None
        self.engine.call(lambda: self.engine.add(PlaybackActivity(path, opts, validation=validation)))

    def _style(self) -> None:
        hidden = {p for p, cb in self.psm_boxes.items() if not cb.isChecked()}
        hidden |= {f"{p}/{part}" for p in self.psm_boxes for part, cb in self.part_boxes.items() if not cb.isChecked()}
        scale = self.opacity.value() / 100.0
        colors = dict(self._colors)
        self.act("playback", "set_style", hidden, scale, colors)

    def _colour(self, psm: str) -> None:
        c = QtWidgets.QColorDialog.getColor(parent=self, title=f"{psm}'s ghost")
        if c.isValid():
            self.set_colour(psm, (c.redF(), c.greenF(), c.blueF()))

    def set_colour(self, psm: str, rgb: tuple[float, float, float]) -> None:
        self._colors[psm] = rgb
        self._style()

    def update_status(self, status: dict[str, Any]) -> None:
        pb = status["activities"].get("playback")
        self.busy.setVisible(pb is not None and pb["state"] == "opening")
        if pb is None:
            self.info.setText("nothing playing")
            return
        if pb["state"] == "opening":
            self.info.setText(f"opening {pb['path']} ...")
            return
        self.timeline.set_state(pb["fraction"], pb["segments"], pb["gaps"], pb["duration_s"])
        self.buttons["toggle_pause"].setText("Play" if pb["state"] == "paused" else "Pause")
        self.spread.setEnabled(bool(pb.get("spread")))
        if self._segments_of != pb["path"]:
            self._segments_of = pb["path"]
            self.segment.clear()
            self.segment.addItems([n for n, _ in pb["segments"]])
        self.info.setText(
            f"{Path(pb['path']).name}: {pb['state']} at {pb['position_s']:.1f} / {pb['duration_s']:.1f} s, "
            f"{pb['speed']:g}x{', loop' if pb['loop'] else ''}; segment {pb['segment'] or '-'}; "
            f"{pb['composited']}/{pb['frames']} frames with ghosts"
            + (f"; {pb['ghost']} ghost" if pb.get("ghost") else "")
            + (f", {pb['ecm_tracking']} ECM tracking ({pb['tracked']})" if pb.get("tracked") else "")
            + "".join(
                f"; {c['psm']} {c['distance_mm']:.1f} mm from the ghost"
                + ("" if c["lag_s"] is None else f" (lag {c['lag_s']:.1f} s)")
                for c in pb.get("follow", [])
            )
            + (f"; out of this arm's reach: {', '.join(pb['warned'])}" if pb.get("warned") else "")
            + (" (calibration: the twin's truth)" if pb.get("oracle") else "")
        )


# --- calibration wizard -------------------------------------------------------------------------------


class CalibrationTab(_Tab):
    """The wizard: intrinsics, hand-eye, API correction of each PSM, in order; each writes the rig."""

    STEPS = (
        ("intrinsics", "1. Camera intrinsics: show the checkerboard all over the image"),
        ("hand-eye", "2. Hand-eye: move the endoscope through still poses, markers in view"),
        ("api PSM1", "3. API correction PSM1: touch each highlighted fiducial, tap the camera pedal"),
        ("api PSM3", "4. API correction PSM3: the same with the other instrument"),
    )

    def __init__(self, win: MainWindow) -> None:
        super().__init__(win)
        lay = QtWidgets.QHBoxLayout(self)
        left = QtWidgets.QVBoxLayout()
        row = QtWidgets.QHBoxLayout()
        row.addWidget(QtWidgets.QLabel("rig folder"))
        self.rig = QtWidgets.QLineEdit(str(win.args_rig or "rig"))
        row.addWidget(self.rig, 1)
        left.addLayout(row)
        self.steps = QtWidgets.QListWidget()
        for _key, text in self.STEPS:
            self.steps.addItem(text)
        self.steps.setCurrentRow(0)
        self.steps.setMaximumHeight(100)
        left.addWidget(self.steps)
        counts = QtWidgets.QHBoxLayout()
        self.views = QtWidgets.QSpinBox()
        self.views.setRange(5, 80)
        self.views.setValue(20)
        self.poses = QtWidgets.QSpinBox()
        self.poses.setRange(3, 80)
        self.poses.setValue(31)
        self.test_poses = QtWidgets.QSpinBox()
        self.test_poses.setRange(0, 40)
        self.test_poses.setValue(10)
        self.touches = QtWidgets.QSpinBox()
        self.touches.setRange(4, 40)
        self.touches.setValue(API_TOUCHES)  # the protocol's: 8 to fit, 8 held out, 8 more for the rig's fit
        # frames registered at each still pose: the twin's operator holds each still, pedal up, for
        # 1 s (the app's twin video: 15 Hz); at a robot, hold still as long as the frames take (10: 1/3 s at 30 Hz)
        self.frames_per_pose = QtWidgets.QSpinBox()
        self.frames_per_pose.setRange(1, 30)
        self.frames_per_pose.setValue(5 if win.engine.kind == "sim" else 10)
        for label, w in (
            ("views", self.views),
            ("fit poses", self.poses),
            ("test poses", self.test_poses),
            ("frames/pose", self.frames_per_pose),
            ("touches", self.touches),
        ):
            counts.addWidget(QtWidgets.QLabel(label))
            counts.addWidget(w)
        left.addLayout(counts)
        buttons = QtWidgets.QHBoxLayout()
        self.start = QtWidgets.QPushButton("Start step")
        self.finish = QtWidgets.QPushButton("Fit now")
        self.finish.setToolTip("stop collecting and fit with what there is")
        self.accept = QtWidgets.QPushButton("Accept touch")
        self.accept.setToolTip("accept the current touch (instead of the camera pedal)")
        self.cancel = QtWidgets.QPushButton("Cancel")
        for b in (self.start, self.finish, self.accept, self.cancel):
            buttons.addWidget(b)
        self.start.clicked.connect(self.start_step)
        self.finish.clicked.connect(lambda: self.engine.call(self._finish_now))
        self.accept.clicked.connect(lambda: self.act("calibration", "accept"))
        self.cancel.clicked.connect(lambda: self.engine.call(lambda: self.engine.remove("calibration")))
        left.addLayout(buttons)
        left.addStretch(1)
        lay.addLayout(left, 2)
        right = QtWidgets.QVBoxLayout()
        self.progress = QtWidgets.QProgressBar()
        self.detail = QtWidgets.QLabel("choose a step and start it")
        self.detail.setWordWrap(True)
        self.verdict = QtWidgets.QLabel("")
        self.verdict.setWordWrap(True)
        f = self.verdict.font()
        f.setBold(True)
        self.verdict.setFont(f)
        right.addWidget(self.progress)
        right.addWidget(self.detail)
        right.addWidget(self.verdict)
        right.addStretch(1)
        lay.addLayout(right, 3)
        self.results: dict[str, dict[str, Any]] = {}

    def _finish_now(self) -> None:
        a = self.engine.activities.get("calibration")
        if a is not None and hasattr(a, "finish_now"):
            a.finish_now(self.engine)

    def start_step(self, key: str | None = None) -> None:
        from dvstear.app.activities import HandEyeActivity, IntrinsicsActivity, TouchActivity
        from dvstear.calibration.rig import Rig

        if not isinstance(key, str):
            key = self.STEPS[max(0, self.steps.currentRow())][0]
        else:
            self.steps.setCurrentRow([k for k, _ in self.STEPS].index(key))
        rig = Rig(self.rig.text().strip() or "rig")
        views, n_fit, n_test, touches = (
            self.views.value(),
            self.poses.value(),
            self.test_poses.value(),
            self.touches.value(),
        )
        self.verdict.setText("")
        eng = self.engine
        seed = eng.config.seed
        per_pose = self.frames_per_pose.value()

        def run() -> None:
            if key == "intrinsics":
                eng.add(IntrinsicsActivity(rig, views=views, seed=seed))
            elif key == "hand-eye":
                eng.add(HandEyeActivity(rig, poses=n_fit, test_poses=n_test, frames_per_pose=per_pose))
            else:
                from dvstear.calibration.kinematic_correction import spread_order, touches_to_fit

                assert eng.sources is not None and eng.sources.task is not None
                names = spread_order(eng.sources.task.fiducials)[:touches]
                eng.add(TouchActivity(rig, key.split()[1], names, n_fit=touches_to_fit(touches)))

        eng.call(run)

    def update_status(self, status: dict[str, Any]) -> None:
        c = status["activities"].get("calibration")
        if c is not None:
            self._show(c)

    def _show(self, c: dict[str, Any]) -> None:
        """The step's progress and results (also its last state, from the verdict's event)."""
        step = c.get("step", "")
        state = c.get("state", "")
        if step == "intrinsics":
            self.progress.setRange(0, c["wanted"])
            self.progress.setValue(c["views"])
            txt = (
                f"intrinsics: {state}; {c['views']}/{c['wanted']} views, "
                f"board coverage {100 * c['coverage']:.0f} % of the image (green cells)"
            )
            if "rms_px" in c:
                txt += (
                    f"; reprojection {c['rms_px'][0]:.3f} / {c['rms_px'][1]:.3f} px, baseline {c['baseline_mm']:.2f} mm"
                )
        elif step == "hand-eye":
            self.progress.setRange(0, max(1, c.get("wanted", 1)))
            self.progress.setValue(c.get("poses", 0))
            spread = c.get("spread", 0.0)
            cond = axis_spread_condition(spread)
            txt = (
                f"hand-eye: {state}; {c.get('poses', 0)}/{c.get('wanted', 0)} still poses registered "
                f"({c.get('fit_poses', 0)} to fit, the rest held out), {c.get('failed', 0)} failed; "
                f"rotation-axis spread {spread:.3f} ({cond})"
            )
            if state == "collecting" and c.get("advice"):
                txt += f"; {c['advice']}"
            for eye, e in (c.get("heldout") or {}).items():
                txt += f"; held-out {eye} {e['mm']:.2f} mm / {e['deg']:.2f} deg"
        else:
            self.progress.setRange(0, max(1, c.get("wanted", 1)))
            self.progress.setValue(c.get("touched", 0))
            txt = f"{step}: {state}; {c.get('touched', 0)}/{c.get('wanted', 0)} touched"
            if c.get("next"):
                txt += f"; next: {c['next']} (highlighted in the left eye)"
            for eye, e in (c.get("heldout_mm") or {}).items():
                txt += (
                    f"; {eye} held-out {e['rigid']:.2f} mm rigid, {e['pose']:.2f} mm pose "
                    f"(fit {c['fit_mm'][eye]:.2f} mm)"
                )
            if c.get("model"):
                txt += f"; recordings use the {c['model']} model"
        if state in ("fitting", "registering"):
            self.progress.setRange(0, 0)  # busy: the fit runs on a worker thread, the video goes on
        self.detail.setText(txt)
        if "verdict" in c:
            self._show_verdict(step, c["verdict"], bool(c.get("good")))

    def _show_verdict(self, step: str, text: str, good: bool) -> None:
        colour = "#1e8c3a" if good else "#c0392b"
        self.verdict.setText(f"<span style='color:{colour}'>{step}: {text}</span>")

    def on_event(self, event: EngineEvent) -> None:
        if event.kind != "verdict":
            return
        step = event.data.get("step", "")
        if event.data.get("status"):
            self._show(event.data["status"])
        self._show_verdict(step, event.message.split(": ", 1)[-1], bool(event.data.get("good")))
        self.results.setdefault(step, {})["verdict"] = event.message
        # the rig now holds this calibration: registrations use it from here on
        from dvstear.calibration.rig import Rig

        rig = Rig(self.rig.text().strip() or "rig")

        def use_rig() -> None:
            if _rig_complete(rig):
                self.engine.rig, self.engine.registration = rig, None

        self.engine.call(use_rig)
        if event.data.get("good") and self.steps.currentRow() < len(self.STEPS) - 1:
            self.steps.setCurrentRow(self.steps.currentRow() + 1)


def _rig_complete(rig: Any) -> bool:
    try:
        rig.camera("left")
        rig.camera("right")
        rig.ecm_T_c("left")
        rig.ecm_T_c("right")
    except Exception:
        return False
    return True


# --- console output -----------------------------------------------------------------------------------


class OutputTab(_Tab):
    """Where the composited eyes go besides this window: the console's monitors, ROS, the stereo display."""

    def __init__(self, win: MainWindow) -> None:
        super().__init__(win)
        from dvstear.playback.gst import gstreamer_support

        lay = QtWidgets.QFormLayout(self)
        screens = QtGui.QGuiApplication.screens()
        names = [
            f"{i}: {s.name() or 'screen'} {s.geometry().width()}x{s.geometry().height()}" for i, s in enumerate(screens)
        ]
        self.left_screen = QtWidgets.QComboBox()
        self.right_screen = QtWidgets.QComboBox()
        for combo, default in ((self.left_screen, 1), (self.right_screen, 2)):
            combo.addItems(names)
            combo.setCurrentIndex(min(default, len(names) - 1))
        self.windows_on = QtWidgets.QCheckBox("left and right eyes full screen on these monitors")
        self.windows_on.toggled.connect(self._windows)
        lay.addRow("left eye on", self.left_screen)
        lay.addRow("right eye on", self.right_screen)
        lay.addRow("console monitors", self.windows_on)
        self.ros = QtWidgets.QCheckBox("publish /<rig>/{left,right}/image_ar for the dVRK's displays")
        self.ros.setEnabled(self.engine.kind in ("ros1", "ros2"))
        if not self.ros.isEnabled():
            self.ros.setToolTip("only with a ROS source")
        self.ros.toggled.connect(self._ros)
        lay.addRow("ROS images", self.ros)
        self.support = gstreamer_support()
        self.gst = QtWidgets.QCheckBox("ghost layer on the colour key to @dvrk:stereo_source:left_ar / right_ar")
        self.gst.setEnabled(self.support.ok)
        self.gst.toggled.connect(self._gst)
        gst_note = QtWidgets.QLabel(
            "GStreamer "
            + (".".join(map(str, self.support.version)) if self.support.version else "not found")
            + (": ready" if self.support.ok else f": {self.support.reason}")
        )
        gst_note.setWordWrap(True)
        lay.addRow("stereo display (AR mode)", self.gst)
        lay.addRow("", gst_note)
        self.eye_windows: list[EyeWindow] = []

    def _windows(self, on: bool) -> None:
        for w in self.eye_windows:
            w.close()
        self.eye_windows = []
        if not on:
            return
        screens = QtGui.QGuiApplication.screens()
        for eye, combo in ((0, self.left_screen), (1, self.right_screen)):
            s = screens[min(combo.currentIndex(), len(screens) - 1)]
            w = EyeWindow(eye, s)
            w.showFullScreen()
            self.eye_windows.append(w)
        self.win.activateWindow()  # the control window stays in front on the side monitor

    def show_frames(self, left: Any, right: Any) -> None:
        for w in self.eye_windows:
            w.set_image(left if w.eye == 0 else right)

    def _ros(self, on: bool) -> None:
        eng = self.engine

        def run() -> None:
            if on:
                assert eng.sources is not None
                out = eng.sources.ar_output()
                if out is None:
                    raise RuntimeError("this source has no AR image output")
                eng.outputs["ros"] = out
            elif "ros" in eng.outputs:
                eng.outputs.pop("ros").close()

        eng.call(run)

    def _gst(self, on: bool) -> None:
        eng = self.engine

        def run() -> None:
            from dvstear.app.engine import GhostLayerOutput
            from dvstear.playback.gst import GstArStreams

            if on:
                w, h = eng.video.cameras[0].size
                eng.outputs["stereo-display"] = GhostLayerOutput(
                    GstArStreams(w, h, getattr(eng.video, "rate_hz", 30.0))
                )
            elif "stereo-display" in eng.outputs:
                eng.outputs.pop("stereo-display").close()

        eng.call(run)


# --- the window ---------------------------------------------------------------------------------------


class MainWindow(QtWidgets.QMainWindow):
    def __init__(
        self, engine: Engine, rig: Path | None = None, recordings: Path | None = None, study: Path | None = None
    ) -> None:
        super().__init__()
        self.engine = engine
        self._seq = -1
        self._ticks = 0
        self.last_status: dict[str, Any] | None = None
        self.closing = False
        self.args_rig = rig
        self.recordings_dir = Path(recordings or "recordings")
        self.setWindowTitle(f"dvstear: {engine.kind}" + (f", rig {rig}" if rig else ""))
        self.resize(1440, 900)
        self.setMinimumSize(1280, 720)
        self.view = StereoView()
        self.tabs = QtWidgets.QTabWidget()
        self.recording = RecordingTab(self)
        self.playback = PlaybackTab(self)
        self.calibration = CalibrationTab(self)
        self.output = OutputTab(self)
        self.tabs.addTab(self.playback, "Playback")
        self.tabs.addTab(self.recording, "Recording")
        self.tabs.addTab(self.calibration, "Calibration")
        self.tabs.addTab(self.output, "Console output")
        self.study = None
        if study is not None:
            from dvstear.app.study_tab import StudyTab

            self.study = StudyTab(self, study)
            self.tabs.addTab(self.study, "Study")
        split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical)
        split.addWidget(self.view)
        split.addWidget(self.tabs)
        split.setStretchFactor(0, 3)
        split.setStretchFactor(1, 2)
        self.setCentralWidget(split)
        self._build_side()
        self.probe = LatencyProbe(parent=self)
        self.probe.start()
        self.latency_label = QtWidgets.QLabel("")
        self.statusBar().addPermanentWidget(self.latency_label)
        self.timer = QtCore.QTimer(self)
        self.timer.timeout.connect(self._refresh)
        self.timer.start(33)

    @property
    def all_tabs(self) -> list[_Tab]:
        tabs: list[_Tab] = [self.recording, self.playback, self.calibration, self.output]
        if self.study is not None:
            tabs.append(self.study)
        return tabs

    def _build_side(self) -> None:
        dock = QtWidgets.QDockWidget("Console", self)
        dock.setFeatures(QtWidgets.QDockWidget.DockWidgetFeature.NoDockWidgetFeatures)
        w = QtWidgets.QWidget()
        lay = QtWidgets.QVBoxLayout(w)
        self.status_text = QtWidgets.QLabel("opening the source ...")
        self.status_text.setTextFormat(QtCore.Qt.TextFormat.RichText)
        self.status_text.setWordWrap(True)
        self.status_text.setMinimumWidth(330)
        self.status_text.setAlignment(QtCore.Qt.AlignmentFlag.AlignTop)
        lay.addWidget(self.status_text)
        row = QtWidgets.QHBoxLayout()
        self.register_btn = QtWidgets.QPushButton("Register task")
        self.register_btn.setToolTip("register the task's markers now (the rig's cameras and corrections)")
        self.register_btn.clicked.connect(lambda: self.engine.call(self.engine.register))
        self.validation = QtWidgets.QCheckBox("validation overlay")
        self.validation.setToolTip("the live instruments as the calibration sees them, drawn over the video")
        self.validation.toggled.connect(self._validation)
        row.addWidget(self.register_btn)
        row.addWidget(self.validation)
        lay.addLayout(row)
        if self.engine.kind == "sim":
            pedals = QtWidgets.QHBoxLayout()
            for button in ("camera", "clutch"):
                b = QtWidgets.QPushButton(f"tap {button} pedal")
                b.setToolTip("the twin's console pedal (on a robot: the operator's foot)")
                b.clicked.connect(lambda _=False, x=button: self.engine.call(lambda: self.engine.tap(x)))
                pedals.addWidget(b)
            lay.addLayout(pedals)
        lay.addWidget(QtWidgets.QLabel("log"))
        self.log = QtWidgets.QPlainTextEdit()
        self.log.setReadOnly(True)
        self.log.setMaximumBlockCount(500)
        lay.addWidget(self.log, 1)
        dock.setWidget(w)
        self.addDockWidget(QtCore.Qt.DockWidgetArea.RightDockWidgetArea, dock)

    def _validation(self, on: bool) -> None:
        def run() -> None:
            a = self.engine.activities.get("playback")
            if a is not None:
                a.validation = on  # type: ignore[attr-defined]

        self.engine.call(run)

    def _refresh(self) -> None:
        self._ticks += 1
        snap = self.engine.snapshot()
        if snap is not None and snap.seq != self._seq:
            self._seq = snap.seq
            self.view.set_images(snap.left, snap.right)
            self.output.show_frames(snap.left, snap.right)
            self.last_status = snap.status
        for ev in self.engine.events():
            self._log(ev)
            for t in self.all_tabs:
                t.on_event(ev)
        if self._ticks % 6 == 0:
            if self.engine.open_error is not None:
                self.status_text.setText(
                    f"<b style='color:#c0392b'>the source did not open:</b> {self.engine.open_error}"
                )
                self.view.message = f"no source: {self.engine.open_error}"
                self.view.update()
            elif self.last_status is not None:
                self._show_status(self.last_status)
                for t in self.all_tabs:
                    t.update_status(self.last_status)
            lat = self.probe.summary()
            self.latency_label.setText(
                f"UI event loop: {lat['median_ms']:.1f} ms median, {lat['p99_ms']:.1f} ms p99 late"
            )

    def _log(self, ev: EngineEvent) -> None:
        colour = {"error": "#c0392b", "warning": "#b9770e", "gap": "#c0392b", "verdict": "#1f618d"}.get(ev.kind)
        stamp = datetime.datetime.fromtimestamp(ev.wall).strftime("%H:%M:%S")
        text = f"{stamp} {ev.message}"
        self.log.appendHtml(f"<span style='color:{colour}'>{text}</span>" if colour else text.replace("<", "&lt;"))
        if ev.kind == "error":
            self.statusBar().showMessage(ev.message, 8000)

    def _show_status(self, s: dict[str, Any]) -> None:
        rows = [f"<b>source</b> {s['source']}" + (" (live clock)" if s["live_clock"] else " (simulated time)")]
        rows.append(
            f"<b>task</b> {s.get('task') or '-'}; <b>rig</b> "
            + (s.get("rig") or ("oracle: the twin&#39;s truth" if s["oracle"] else "none"))
        )
        rows.append("<b>streams</b>")
        for name, st in s["streams"].items():
            colour = "#c0392b" if st["stale"] else "#1e8c3a"
            lat = st.get("latency_ms")
            lat_txt = f", latency {lat:.1f} ms" if lat is not None and math.isfinite(lat) else ""
            missed = f", {st['missed']} missed" if st.get("missed") else ""
            stale = " STALE" if st["stale"] else ""
            rows.append(
                f"&nbsp;&nbsp;<span style='color:{colour}'>{name}</span>: {st['rate_hz']:.0f} Hz, "
                f"age {st['age_ms']:.0f} ms{lat_txt}{missed}<b style='color:#c0392b'>{stale}</b>"
            )
        rec = s["activities"].get("recording")
        sensor = (rec or {}).get("sensor")
        if sensor is None:
            rows.append("<b>collision sensor</b> read while recording a wire chaser")
        else:
            ok = sensor.get("connected")
            rows.append(
                "<b>collision sensor</b> "
                + (
                    "<span style='color:#1e8c3a'>connected</span>"
                    if ok
                    else "<span style='color:#c0392b'>not answering</span>"
                )
                + (", CONTACT" if sensor.get("contact") else "")
            )
        reg = s.get("registration")
        if reg is None:
            rows.append(
                "<b>registration</b> none yet (Register task, or it happens when a playback or recording starts)"
            )
        else:
            markers = ", ".join(map(str, reg.get("markers") or [])) or "-"
            what = "the twin's truth (oracle)" if reg.get("oracle") else ("stereo" if reg.get("stereo") else "per eye")
            rows.append(
                f"<b>registration</b> {what}: markers {markers}; reprojection {reg['rms_px']:.2f} px; "
                f"{reg['age_s']:.0f} s old"
            )
        btn = s.get("buttons") or {}
        if btn:
            rows.append("<b>pedals</b> " + ", ".join(f"{k} {'down' if v else 'up'}" for k, v in sorted(btn.items())))
        if s.get("outputs"):
            rows.append("<b>outputs</b> " + ", ".join(s["outputs"]))
        rows.append(f"<b>engine</b> {s['engine']['frames']} frames, loop {s['engine']['loop_ms_median']:.1f} ms")
        self.status_text.setText("<br>".join(rows))
        self.view.banner = (
            "calibration: the twin's truth (oracle) - for demonstrations, not measurements"
            if (reg or {}).get("oracle") or (s.get("oracle") and not s.get("rig"))
            else ""
        )

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:
        """Closing during a recording closes the recording cleanly (complete on disk) before the sources."""
        self.closing = True
        self.timer.stop()
        for w in self.output.eye_windows:
            w.close()
        self.statusBar().showMessage("closing: finishing the recording and the sources ...")
        QtWidgets.QApplication.processEvents()
        self.engine.stop()
        event.accept()
