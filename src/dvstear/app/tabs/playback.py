"""The playback screen: the ghosts' controls, the timeline, speed, loop, segments and style."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

from PySide6 import QtCore, QtWidgets

from dvstear.app.activities import PlaybackActivity
from dvstear.app.status import EngineStatus
from dvstear.app.tabs.base import Tab as _Tab
from dvstear.app.widgets import Timeline

if TYPE_CHECKING:
    from dvstear.app.window import MainWindow

log = logging.getLogger(__name__)

__all__ = ["PlaybackTab"]


SPEEDS = ("0.25", "0.5", "0.75", "1", "1.25", "1.5", "2")
PARTS = ("shaft", "body", "jaw_left", "jaw_right")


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
            b.clicked.connect(lambda _=False, a=action: self.act(PlaybackActivity, lambda p: p.apply(a)))
            self.buttons[action] = b
            ctl.addWidget(b)
        self.speed = QtWidgets.QComboBox()
        self.speed.addItems([f"{s}x" for s in SPEEDS])
        self.speed.setCurrentIndex(3)
        self.speed.currentIndexChanged.connect(self._set_speed)
        self.loop = QtWidgets.QCheckBox("loop")
        self.loop.toggled.connect(lambda on: self.act(PlaybackActivity, lambda p: p.set_loop(on)))
        self.segment = QtWidgets.QComboBox()
        self.segment.setMinimumWidth(100)
        go = QtWidgets.QPushButton("Start at")
        go.setToolTip("the ghosts start at the chosen segment")
        go.clicked.connect(self._start_at_segment)
        ctl.addWidget(QtWidgets.QLabel("speed"))
        ctl.addWidget(self.speed)
        ctl.addWidget(self.loop)
        ctl.addStretch(1)
        ctl.addWidget(go)
        ctl.addWidget(self.segment)
        lay.addLayout(ctl)
        self.timeline = Timeline()
        self.timeline.seek.connect(lambda f: self.act(PlaybackActivity, lambda p: p.seek_fraction(f)))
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
        self.spread.toggled.connect(lambda on: self.act(PlaybackActivity, lambda p: p.set_spread(on)))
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
        self.act(PlaybackActivity, lambda p: p.set_style(hidden, scale, colors))

    def _start_at_segment(self) -> None:
        segment = self.segment.currentText()
        self.act(PlaybackActivity, lambda p: p.seek_segment(segment))

    def _set_speed(self, index: int) -> None:
        speed = float(SPEEDS[index])
        self.act(PlaybackActivity, lambda p: p.set_speed(speed))

    def _colour(self, psm: str) -> None:
        c = QtWidgets.QColorDialog.getColor(parent=self, title=f"{psm}'s ghost")
        if c.isValid():
            self.set_colour(psm, (c.redF(), c.greenF(), c.blueF()))

    def set_colour(self, psm: str, rgb: tuple[float, float, float]) -> None:
        self._colors[psm] = rgb
        self._style()

    def update_status(self, status: EngineStatus) -> None:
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
