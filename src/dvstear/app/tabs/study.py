"""The study screen: the next participant's next step as one button (``dvstear study next`` on the engine)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

from PySide6 import QtCore, QtWidgets

from dvstear.app.activities import TrialActivity
from dvstear.app.engine import EngineEvent
from dvstear.app.status import EngineStatus
from dvstear.app.tabs.base import Tab as _Tab

if TYPE_CHECKING:
    from dvstear.app.window import MainWindow

__all__ = ["StudyTab", "SuccessDialog", "TlxDialog"]


class TlxDialog(QtWidgets.QDialog):
    """The NASA-TLX: six ratings (0-100) and the 15 pairwise choices, scored by :mod:`dvstear.study.tlx`."""

    def __init__(self, participant: str, task: str, parent: QtWidgets.QWidget | None = None) -> None:
        from dvstear.study.tlx import PAIRS, SUBSCALES

        super().__init__(parent)
        self.setWindowTitle(f"NASA-TLX: {participant}, {task}")
        lay = QtWidgets.QVBoxLayout(self)
        form = QtWidgets.QFormLayout()
        self.sliders: dict[str, QtWidgets.QSlider] = {}
        for sub in SUBSCALES:
            s = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
            s.setRange(0, 100)
            s.setSingleStep(5)
            s.setValue(50)
            value = QtWidgets.QLabel("50")
            s.valueChanged.connect(lambda v, lab=value: lab.setText(str(v)))
            row = QtWidgets.QHBoxLayout()
            row.addWidget(s, 1)
            row.addWidget(value)
            form.addRow(sub, row)
            self.sliders[sub] = s
        lay.addLayout(form)
        lay.addWidget(QtWidgets.QLabel("Which of each pair contributed more to the workload of this task?"))
        grid = QtWidgets.QGridLayout()
        self.pairs: list[tuple[QtWidgets.QRadioButton, QtWidgets.QRadioButton, tuple[str, str]]] = []
        for k, (a, b) in enumerate(PAIRS):
            group = QtWidgets.QButtonGroup(self)
            ra, rb = QtWidgets.QRadioButton(a), QtWidgets.QRadioButton(b)
            group.addButton(ra)
            group.addButton(rb)
            grid.addWidget(ra, k // 3, 2 * (k % 3))
            grid.addWidget(rb, k // 3, 2 * (k % 3) + 1)
            self.pairs.append((ra, rb, (a, b)))
        lay.addLayout(grid)
        self.note = QtWidgets.QLabel("")
        lay.addWidget(self.note)
        bb = QtWidgets.QDialogButtonBox(
            QtWidgets.QDialogButtonBox.StandardButton.Ok | QtWidgets.QDialogButtonBox.StandardButton.Cancel
        )
        bb.accepted.connect(self._ok)
        bb.rejected.connect(self.reject)
        lay.addWidget(bb)

    def answers(self) -> tuple[dict[str, float], list[str]] | None:
        ratings = {k: float(s.value()) for k, s in self.sliders.items()}
        choices = []
        for ra, rb, (a, b) in self.pairs:
            if not (ra.isChecked() or rb.isChecked()):
                return None
            choices.append(a if ra.isChecked() else b)
        return ratings, choices

    def _ok(self) -> None:
        if self.answers() is None:
            self.note.setText("<span style='color:#c0392b'>choose one of every pair</span>")
            return
        self.accept()


class SuccessDialog(QtWidgets.QDialog):
    """The coordinator's per-post success of a pick-and-place trial."""

    def __init__(self, trial: str, posts: list[str], parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle(f"per-post success: {trial}")
        lay = QtWidgets.QVBoxLayout(self)
        lay.addWidget(QtWidgets.QLabel("Tick each post that got its bead:"))
        self.boxes = {p: QtWidgets.QCheckBox(p) for p in posts}
        for b in self.boxes.values():
            lay.addWidget(b)
        bb = QtWidgets.QDialogButtonBox(
            QtWidgets.QDialogButtonBox.StandardButton.Ok | QtWidgets.QDialogButtonBox.StandardButton.Cancel
        )
        bb.accepted.connect(self.accept)
        bb.rejected.connect(self.reject)
        lay.addWidget(bb)

    def posts(self) -> dict[str, bool]:
        return {p: b.isChecked() for p, b in self.boxes.items()}


class StudyTab(_Tab):
    def __init__(self, win: MainWindow, path: Path) -> None:
        from dvstear.study.folder import Study

        super().__init__(win)
        self.study = Study(path)
        lay = QtWidgets.QHBoxLayout(self)
        left = QtWidgets.QVBoxLayout()
        row = QtWidgets.QHBoxLayout()
        row.addWidget(QtWidgets.QLabel("participant"))
        self.participant = QtWidgets.QComboBox()
        self.participant.addItems(sorted(self.study.participants))
        self.participant.currentTextChanged.connect(lambda _t: self.refresh())
        row.addWidget(self.participant, 1)
        left.addLayout(row)
        self.next_label = QtWidgets.QLabel("")
        self.next_label.setWordWrap(True)
        f = self.next_label.font()
        f.setPointSize(f.pointSize() + 2)
        f.setBold(True)
        self.next_label.setFont(f)
        left.addWidget(self.next_label)
        buttons = QtWidgets.QHBoxLayout()
        self.run = QtWidgets.QPushButton("Run next step")
        self.run.clicked.connect(self.run_next)
        self.interrupt = QtWidgets.QPushButton("Interrupt trial")
        self.interrupt.clicked.connect(lambda: self.act(TrialActivity, lambda a: a.interrupt()))
        buttons.addWidget(self.run)
        buttons.addWidget(self.interrupt)
        left.addLayout(buttons)
        self.twin_answers = QtWidgets.QCheckBox("the twin's simulated participant answers the questionnaires")
        self.twin_answers.setVisible(win.engine.kind == "sim")
        self.twin_answers.setChecked(win.engine.kind == "sim")
        left.addWidget(self.twin_answers)
        self.state = QtWidgets.QLabel("")
        self.state.setWordWrap(True)
        left.addWidget(self.state)
        self.break_bar = QtWidgets.QProgressBar()
        self.break_bar.setVisible(False)
        left.addWidget(self.break_bar)
        left.addStretch(1)
        lay.addLayout(left, 2)
        right = QtWidgets.QVBoxLayout()
        right.addWidget(QtWidgets.QLabel("schedule"))
        self.schedule = QtWidgets.QListWidget()
        right.addWidget(self.schedule)
        lay.addLayout(right, 2)
        self._break: dict[str, Any] | None = None
        self.refresh()

    def refresh(self) -> None:
        pid = self.participant.currentText()
        if not pid:
            self.next_label.setText("the study has no participants")
            return
        done = self.study.done_steps(pid)
        nxt = self.study.next_step(pid)
        self.schedule.clear()
        for step in self.study.schedule(pid):
            mark = "done" if step.key in done else ("next" if nxt and nxt[0].key == step.key else "")
            ar = " (AR)" if step.ar else ""
            item = QtWidgets.QListWidgetItem(
                f"{'✓' if mark == 'done' else '→' if mark == 'next' else ' '} {step.key}{ar}"
            )
            self.schedule.addItem(item)
            if mark == "next":
                self.schedule.setCurrentItem(item)
        group = self.study.group(pid)
        if nxt is None:
            self.next_label.setText(f"{pid} ({group}) has finished the session")
            self.run.setEnabled(False)
            return
        step, attempt = nxt
        what = {
            "trial": "a trial " + ("WITH the expert's ghosts (AR)" if step.ar else "without AR"),
            "break": f"a break of {step.minutes:g} min",
            "questionnaire": "the NASA-TLX questionnaire",
        }.get(step.kind, step.kind)
        again = f", attempt {attempt}" if attempt > 1 else ""
        self.next_label.setText(f"{pid} ({group}): next {step.key}: {what}{again}")
        self._enable()

    def _enable(self) -> None:
        """One step at a time: the button waits for a running trial or break to end."""
        status = self.win.last_status
        trial = status is not None and "trial" in status["activities"]
        busy = self._break is not None or trial
        self.run.setEnabled(not busy and self.study.next_step(self.participant.currentText()) is not None)
        self.interrupt.setEnabled(trial)

    def run_next(self) -> None:
        pid = self.participant.currentText()
        nxt = self.study.next_step(pid)
        if nxt is None:
            return
        step, _attempt = nxt
        if step.kind == "trial":
            study = self.study
            self.run.setEnabled(False)
            self.engine.call(lambda: self.engine.add(TrialActivity(study, pid)))
        elif step.kind == "break":
            self._start_break(pid, step.minutes)
        elif step.kind == "questionnaire":
            self._questionnaire(pid, step.task)

    def _start_break(self, pid: str, minutes: float) -> None:
        from dvstear.study.runner import run_break

        state: dict[str, Any] = {"left": minutes * 60.0, "total": minutes * 60.0, "done": False, "error": None}
        self._break = state

        def tick(left: float, total: float) -> None:
            state["left"], state["total"] = left, total

        def work() -> None:
            try:
                run_break(self.study, pid, wait=True, tick=tick)
            except Exception as exc:
                state["error"] = str(exc)
            state["done"] = True

        threading.Thread(target=work, name="dvstear-break", daemon=True).start()
        self.break_bar.setVisible(True)
        self.run.setEnabled(False)

    def _questionnaire(self, pid: str, task: str) -> None:
        if self.engine.kind == "sim" and self.twin_answers.isChecked():
            from dvstear.study.simulate import simulated_answers

            ratings, choices = simulated_answers(self.study, pid, task)
            self._record_tlx(pid, task, ratings, choices)
            return
        dlg = TlxDialog(pid, task, self)
        if dlg.exec() == QtWidgets.QDialog.DialogCode.Accepted:
            answers = dlg.answers()
            assert answers is not None
            self._record_tlx(pid, task, *answers)

    def _record_tlx(self, pid: str, task: str, ratings: dict[str, float], choices: list[str]) -> None:
        try:
            scores = self.study.record_tlx(pid, task, ratings, choices)
        except Exception as exc:
            self.win.log.appendPlainText(f"NASA-TLX not stored: {exc}")
            return
        self.win.log.appendPlainText(
            f"{pid} {task}: NASA-TLX raw {scores['raw']:.1f}, weighted {scores['weighted']:.1f}"
        )
        self.refresh()

    def _success(self, trial: str) -> None:
        from dvstear.tasks.definition import load_task

        pp = load_task("pick-and-place").pick_and_place
        posts = [p.name for p in pp.posts] if pp is not None else []
        dlg = SuccessDialog(trial, posts, self)
        if dlg.exec() == QtWidgets.QDialog.DialogCode.Accepted:
            pid = self.participant.currentText()
            self.study.record_success(pid, trial, dlg.posts())
            self.win.log.appendPlainText(f"{trial}: {sum(dlg.posts().values())} of {len(posts)} posts entered")

    def update_status(self, status: EngineStatus) -> None:
        b = self._break
        if b is not None:
            self.break_bar.setRange(0, max(1, int(b["total"])))
            self.break_bar.setValue(int(b["total"] - b["left"]))
            left = max(0.0, b["left"])
            self.state.setText(f"break: {int(left) // 60}:{int(left) % 60:02d} left")
            if b["done"]:
                self._break = None
                self.break_bar.setVisible(False)
                self.state.setText("break done" if not b["error"] else f"break: {b['error']}")
                self.refresh()
            return
        self._enable()
        t = status["activities"].get("trial")
        if t is None:
            return
        st = t.get("state")
        ar = "with the ghosts" if t.get("ar_shown") else ("AR trial, ghosts not shown" if t.get("ar") else "no AR")
        if st == "waiting":
            self.state.setText(f"{t.get('name')}: {ar}; waiting for the participant's quick tap of the camera pedal")
        elif st == "recording":
            self.state.setText(
                f"{t.get('name')}: recording, {t.get('elapsed_s', 0):.1f} s ({ar}); "
                "the end tap of the camera pedal stops it"
            )

    def on_event(self, event: EngineEvent) -> None:
        if event.kind != "trial":
            return
        self.state.setText(event.message)
        self.refresh()
        if event.data.get("task") == "pick-and-place" and event.data.get("status") == "done":
            if not event.data.get("success_entered"):
                self._success(str(event.data["name"]))
            else:
                self.win.log.appendPlainText("the twin's per-post success entered (a dropped bead misses its post)")
        QtCore.QTimer.singleShot(0, self.refresh)
