"""``dvstear app``: the operator application (Qt), and its ``--screenshot`` run."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from dvstear.cli.common import UsageError, add_source_options, source_config

__all__ = ["add_parser", "demonstration", "run_app"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "app",
        help="the operator application: live view, calibration wizard, recording, playback, study (Qt)",
        description="One window for the console: both eyes with the ghosts, the sources' status and the task's "
        "registration; screens for the calibration wizard, recording, playback and the console's outputs "
        "(full-screen eyes, ROS images, the stereo display's AR streams), and the study with --study. With "
        "--source sim the twin runs on the live clock, like a robot (--sim-time: as fast as it computes).",
    )
    add_source_options(p, resolution="960x540", fps=15.0)
    p.add_argument("--task", default="wire-chaser", help="the task set up at the console")
    p.add_argument("--rig", type=Path, help="rig folder (the calibrations; the wizard writes there too)")
    p.add_argument(
        "--oracle", action="store_true", help="the twin without a rig: its true calibration (said on screen)"
    )
    p.add_argument("--study", type=Path, help="a study folder (dvstear study init): the study screen")
    p.add_argument("--recordings", type=Path, default=Path("recordings"), help="where recordings go")
    p.add_argument("--play", type=Path, help="a recording to play from the start")
    p.add_argument(
        "--ghost",
        choices=("expert", "rcm"),
        default="expert",
        help="the Playback screen's ghost: expert (the paper's) or rcm (held by this robot's arm)",
    )
    p.add_argument(
        "--tab", choices=("playback", "recording", "calibration", "output", "study"), help="the screen shown first"
    )
    p.add_argument(
        "--ecm-tracking",
        choices=("kinematic", "visual", "fused"),
        default="kinematic",
        help="the Playback screen's ECM tracking: kinematic (the paper's), visual (the markers), fused (both)",
    )
    p.add_argument("--sim-time", action="store_true", help="the twin in simulated time (as fast as it computes)")
    p.add_argument("--screenshot", type=Path, help="save a screenshot of the main window to this PNG, then exit")
    p.add_argument("--after", type=float, default=10.0, help="with --screenshot: seconds of playback first")
    p.add_argument("--size", default="1600x1000", help="the main window's size (at least 1280x720)")
    p.set_defaults(func=run_app)


def demonstration(args: argparse.Namespace, out_root: Path | None = None) -> tuple[Path, list[str]]:
    """Where the twin's expert demonstration for this task and twin is kept, and the ``dvstear record``
    command that records it (the oracle calibration, started and ended by the expert's pedal taps)."""
    from dvstear import __version__
    from dvstear.sim.cache import cache_root

    root = out_root or cache_root() or Path(args.recordings)
    key = f"{args.task}-{args.setup}-{args.seed}-{args.errors.replace(':', '_')}-{args.resolution}-{__version__}"
    path = root / "demonstrations" / f"expert-{key}"
    cmd = [
        sys.executable,
        "-m",
        "dvstear.cli.main",
        "record",
        "--source",
        "sim",
        "--oracle",
        "--task",
        args.task,
        "--setup",
        args.setup,
        "--seed",
        str(args.seed),
        "--errors",
        args.errors,
        "--resolution",
        args.resolution,
        "--pedal-control",
        "camera",
        "--duration",
        "600",
        "--out",
        str(path),
    ]
    return path / f"{path.name}.mcap", cmd


def _process_age_s() -> float:
    """Seconds since this process started (Linux; 0 elsewhere)."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return max(0.0, uptime - ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return 0.0


def run_app(args: argparse.Namespace) -> int:
    from dvstear.calibration.rig import Rig
    from dvstear.sim.endoscope import parse_resolution

    if args.rig and args.oracle:
        raise UsageError("--rig and --oracle exclude each other")
    kind, cfg = source_config(args, task=args.task)
    if args.oracle and kind != "sim":
        raise UsageError("--oracle is the twin's truth: only with --source sim")
    if kind == "recording":
        raise UsageError("the app runs on a console: --source sim, ros1 or ros2")
    cfg.realtime = kind == "sim" and not args.sim_time
    oracle = args.oracle or (kind == "sim" and args.rig is None)
    w, h = parse_resolution(args.size)
    if w < 1280 or h < 720:
        raise UsageError("--size: the main window is at least 1280x720")
    if args.screenshot is not None and not args.after >= 0:
        raise UsageError("--after must be 0 or more seconds")
    if args.study is not None and not (args.study / "study.yaml").exists():
        raise UsageError(f"{args.study} is not a study folder (dvstear study init makes one)")

    if not (os.environ.get("QT_QPA_PLATFORM") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        if args.screenshot is None:
            raise UsageError(
                "no display (DISPLAY is not set): run it on the console's desktop, under Xvfb, "
                "or with QT_QPA_PLATFORM=offscreen (or --screenshot)"
            )
        os.environ["QT_QPA_PLATFORM"] = "offscreen"  # a screenshot needs no screen
    from PySide6 import QtWidgets

    from dvstear.app.engine import Engine
    from dvstear.app.window import MainWindow

    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(["dvstear"])
    engine = Engine(kind, cfg, rig=Rig(args.rig) if args.rig else None, oracle=oracle, study=args.study)
    win = MainWindow(engine, rig=args.rig, recordings=args.recordings, study=args.study)
    win.resize(w, h)
    win.playback.ghost.setCurrentText(args.ghost)
    win.playback.tracking.setCurrentText(args.ecm_tracking)
    if args.tab:
        names = {
            "playback": win.playback,
            "recording": win.recording,
            "calibration": win.calibration,
            "output": win.output,
        }
        if win.study is not None:
            names["study"] = win.study
        if args.tab in names:
            win.tabs.setCurrentWidget(names[args.tab])
    win.show()
    engine.start()
    startup_s = _process_age_s()
    if oracle and args.screenshot is None:
        sys.stderr.write("no --rig: the twin's true calibration is used (demonstration only; said on screen)\n")

    shot: dict[str, Any] = {"startup_s": startup_s}
    if args.play is not None:
        win.playback.add_recording(str(args.play))
        win.playback.start(str(args.play))
    elif args.screenshot is not None and kind == "sim":
        demo, cmd = demonstration(args)
        if demo.exists():
            win.playback.add_recording(str(demo))
            win.playback.start(str(demo))
        else:
            _record_in_background(win, demo, cmd)
    if args.screenshot is not None:
        # kept by the window: a slot of a collected object never fires
        win._screenshot_run = _ScreenshotRun(app, win, engine, args.screenshot, args.after, shot)  # type: ignore[attr-defined]
    code = app.exec()
    if args.screenshot is not None:
        print(json.dumps(shot, indent=2, default=str))
        return int(shot.get("exit", code))
    return int(code)


def _record_in_background(win: Any, demo: Path, cmd: list[str]) -> None:
    """Record the twin's expert demonstration with ``dvstear record`` (a process of its own), then play it."""
    from PySide6 import QtCore

    win.log.appendPlainText(f"recording the twin's expert demonstration into {demo.parent} (once; kept for next time)")
    demo.parent.parent.mkdir(parents=True, exist_ok=True)
    proc = QtCore.QProcess(win)
    proc.setProgram(cmd[0])
    proc.setArguments(cmd[1:])
    proc.setProcessChannelMode(QtCore.QProcess.ProcessChannelMode.MergedChannels)

    def done(code: int, _status: Any) -> None:
        out = bytes(proc.readAll().data()).decode(errors="replace").strip().splitlines()
        if code == 0 and demo.exists():
            win.log.appendPlainText(out[-1] if out else f"wrote {demo}")
            win.playback.add_recording(str(demo))
            win.playback.start(str(demo))
        else:
            win.log.appendPlainText("the demonstration was not recorded: " + " / ".join(out[-3:]))

    proc.finished.connect(done)
    proc.start()
    win._demo_process = proc  # kept alive with the window


class _ScreenshotRun:
    """``--screenshot``: once a playback has composited ghosts for ``after`` seconds, save the window and quit."""

    LIMIT_S = 240.0  # beyond ``after``: the source or the demonstration never came

    def __init__(self, app: Any, win: Any, engine: Any, path: Path, after: float, doc: dict[str, Any]) -> None:
        from PySide6 import QtCore

        self.app, self.win, self.engine, self.path, self.after, self.doc = app, win, engine, Path(path), after, doc
        self.t0 = time.monotonic()
        self.playing_since: float | None = None
        self.timer = QtCore.QTimer(win)
        self.timer.timeout.connect(self.check)
        self.timer.start(200)

    def check(self) -> None:
        st = self.win.last_status or {}
        pb = (st.get("activities") or {}).get("playback") or {}
        now = time.monotonic()
        if self.playing_since is None and pb.get("composited", 0) > 0:
            self.playing_since = now
            self.win.probe.reset()  # the latency measured while the video and the compositor run
        ready = self.playing_since is not None and now - self.playing_since >= self.after
        timed_out = now - self.t0 > self.after + self.LIMIT_S
        if not (ready or timed_out or self.engine.open_error is not None):
            return
        self.timer.stop()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        img = self.win.grab()
        ok = img.save(str(self.path))
        self.doc.update(
            screenshot=str(self.path),
            saved=bool(ok),
            size=[img.width(), img.height()],
            playing_s=None if self.playing_since is None else now - self.playing_since,
            ui_latency_ms=self.win.probe.summary(),
            playback=pb,
            streams=st.get("streams"),
            registration=st.get("registration"),
        )
        if not ok or not ready:
            self.doc["exit"] = 1
            self.doc["error"] = (
                f"no playback within {self.after + self.LIMIT_S:.0f} s" if not ready else "the screenshot was not saved"
            )
        self.win.close()
        self.app.quit()
