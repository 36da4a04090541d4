"""The calibration screen: the wizard (cameras, hand-eye, touches) and its verdicts."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

from PySide6 import QtWidgets

from dvstear.app.activities import HandEyeActivity, IntrinsicsActivity, TouchActivity
from dvstear.app.engine import EngineEvent
from dvstear.app.status import CalibrationStatus, EngineStatus
from dvstear.app.tabs.base import Tab as _Tab
from dvstear.calibration.handeye import axis_spread_condition
from dvstear.calibration.kinematic_correction import API_TOUCHES

if TYPE_CHECKING:
    from dvstear.app.window import MainWindow

log = logging.getLogger(__name__)

__all__ = ["CalibrationTab"]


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
        self.accept.clicked.connect(lambda: self.act(TouchActivity, lambda a: a.accept()))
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

    def update_status(self, status: EngineStatus) -> None:
        c = status["activities"].get("calibration")
        if c is not None:
            self._show(c)

    def _show(self, c: CalibrationStatus) -> None:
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
