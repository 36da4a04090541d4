"""Screenshots of each of the operator app's screens, for the README: the app driven as a person would.

Run under a display (Xvfb on a headless machine); the images go to ``docs/app/``::

    xvfb-run -s "-screen 0 1920x1200x24" .venv/bin/python scripts/app_screenshots.py [--out docs/app]

The twin on the live clock with the oracle calibration (said on screen), a demonstration playing,
then a recording, the calibration wizard's board step, the console outputs and a study.
"""

from __future__ import annotations

import argparse
import copy
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, default=Path("docs/app"))
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    from PySide6 import QtWidgets

    from dvstear.app.engine import Engine
    from dvstear.app.window import MainWindow
    from dvstear.cli.app import demonstration
    from dvstear.sources.factory import SourceConfig
    from dvstear.study.folder import Study
    from dvstear.study.simulate import QUICK_PROTOCOL

    ns = argparse.Namespace(
        task="wire-chaser", setup="A", seed=0, errors="realistic", resolution="960x540", recordings="recordings"
    )
    demo, cmd = demonstration(ns)
    if not demo.exists():
        subprocess.run(cmd, check=True)
    tmp = Path(tempfile.mkdtemp(prefix="dvstear-shots-"))
    protocol = copy.deepcopy(QUICK_PROTOCOL)
    study = Study.create(tmp / "study", [{"participant": f"P{i:02d}"} for i in range(1, 5)], protocol, seed=1)
    study.set_demonstration("wire-chaser", demo)

    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(["dvstear"])
    engine = Engine(
        "sim", SourceConfig(resolution=(960, 540), video_fps=15.0, realtime=True), oracle=True, study=study.path
    )
    win = MainWindow(engine, recordings=tmp / "recordings", study=study.path)
    win.resize(1600, 1000)
    win.show()
    engine.start()

    def wait(seconds: float, until=None) -> None:  # type: ignore[no-untyped-def]
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            app.processEvents()
            if until is not None and until():
                return
            time.sleep(0.01)

    def shot(name: str) -> None:
        wait(0.6)
        path = args.out / f"{name}.png"
        win.grab().save(str(path))
        print(path)

    def status(slot: str) -> dict:
        return ((win.last_status or {}).get("activities") or {}).get(slot) or {}

    engine.wait_open(120)
    # playback, with the live validation overlay
    win.validation.setChecked(True)
    win.playback.add_recording(str(demo))
    win.playback.play.click()
    wait(120, lambda: status("playback").get("composited", 0) > 30)
    win.playback.speed.setCurrentIndex(2)  # 0.75x
    wait(4)
    shot("playback")
    # recording while the ghosts play
    win.tabs.setCurrentWidget(win.recording)
    win.recording.pedal.setCurrentIndex(2)
    win.recording.arm.click()
    wait(6)
    win.recording.mark.click()
    wait(3)
    shot("recording")
    win.recording.stop.click()
    wait(10, lambda: win.recording.table.rowCount() > 0)
    wait(1)
    shot("recording-done")
    # the wizard's first step: the board held in view, the coverage shown
    win.tabs.setCurrentWidget(win.calibration)
    win.calibration.rig.setText(str(tmp / "rig"))
    win.calibration.views.setValue(20)
    win.calibration.start.click()
    wait(60, lambda: status("calibration").get("views", 0) >= 8)
    shot("calibration")
    wait(120, lambda: "intrinsics" in win.calibration.verdict.text() or "camera" in win.calibration.verdict.text())
    shot("calibration-verdict")
    # the API-correction step: the next fiducial circled, a pedal tap per touch (the twin's operator)
    win.calibration.start_step("api PSM1")
    wait(120, lambda: status("calibration").get("touched", 0) >= 3)
    shot("calibration-touch")
    win.calibration.cancel.click()
    wait(2)
    # console outputs
    win.tabs.setCurrentWidget(win.output)
    shot("output")
    # the study
    win.tabs.setCurrentWidget(win.study)
    ar = next(p for p in sorted(study.participants) if study.group(p) == "AR")
    win.study.participant.setCurrentText(ar)
    win.study.run.click()
    wait(120, lambda: status("trial").get("state") == "recording")
    wait(5)
    shot("study")
    win.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
