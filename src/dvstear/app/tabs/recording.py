"""The recording screen: the task's registration, start, marks and stop, the streams' health."""

from __future__ import annotations

import datetime
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from PySide6 import QtGui, QtWidgets

from dvstear.app.activities import RecordingActivity
from dvstear.app.engine import EngineEvent
from dvstear.app.status import EngineStatus
from dvstear.app.tabs.base import Tab as _Tab

if TYPE_CHECKING:
    from dvstear.app.window import MainWindow

log = logging.getLogger(__name__)

__all__ = ["RecordingTab"]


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
        self.start_now.clicked.connect(lambda: self.act(RecordingActivity, lambda a: a.start_now()))
        self.mark.clicked.connect(lambda: self.act(RecordingActivity, lambda a: a.mark()))
        self.stop.clicked.connect(lambda: self.act(RecordingActivity, lambda a: a.stop()))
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

        task = self.task.currentText() or "task"
        name = self.name.text().strip() or f"{task}_{datetime.datetime.now():%Y%m%d_%H%M%S}"
        out = Path(self.folder.text()) / name
        pedal = {0: "camera", 1: "clutch", 2: None}[self.pedal.currentIndex()]
        duration = self.duration.value()
        self.gaps.clear()
        self.name.clear()
        self.engine.call(lambda: self.engine.add(RecordingActivity(out, pedal=pedal, duration_s=duration)))

    def update_status(self, status: EngineStatus) -> None:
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
