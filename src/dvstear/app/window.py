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

from PySide6 import QtCore, QtGui, QtWidgets

from dvstear.app.engine import Engine, EngineEvent
from dvstear.app.status import EngineStatus
from dvstear.app.tabs import CalibrationTab, OutputTab, PlaybackTab, RecordingTab
from dvstear.app.tabs.base import Tab as _Tab
from dvstear.app.widgets import LatencyProbe, StereoView

log = logging.getLogger(__name__)

__all__ = ["MainWindow"]


class MainWindow(QtWidgets.QMainWindow):
    def __init__(
        self, engine: Engine, rig: Path | None = None, recordings: Path | None = None, study: Path | None = None
    ) -> None:
        super().__init__()
        self.engine = engine
        self._seq = -1
        self._ticks = 0
        self.last_status: EngineStatus | None = None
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
            from dvstear.app.tabs.study import StudyTab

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

    def _show_status(self, s: EngineStatus) -> None:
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
        sensor = rec.get("sensor") if rec is not None else None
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
