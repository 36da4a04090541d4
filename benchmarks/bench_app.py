"""The operator app's responsiveness: the UI event loop's latency while the twin's video and the compositor run.

Measured on Qt's offscreen platform (the same widgets and event loop as on a desktop, without a
display): a precise 20 ms timer on the UI thread, its lateness in ms (median, p99, max). The
baseline in the same run is the same window with nothing running; then the twin on the live clock
(like a robot) at the given resolution and rate, with a demonstration playing (ghosts composited on
every frame). Also the app's start-up (process start to the window shown, ``dvstear app
--screenshot``'s own figure) and the engine's frames per second.

    python benchmarks/bench_app.py [--seconds 20] [--resolution 960x540] [--fps 15] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def _demonstration(args: argparse.Namespace) -> Path:
    from dvstear.cli.app import demonstration

    ns = argparse.Namespace(
        task="wire-chaser", setup="A", seed=0, errors="realistic", resolution=args.resolution, recordings="recordings"
    )
    path, cmd = demonstration(ns)
    if not path.exists():
        print(f"recording the twin's expert demonstration once: {path}", file=sys.stderr)
        subprocess.run(cmd, check=True, capture_output=True)
    return path


def _probe(app, probe, seconds: float) -> dict:  # type: ignore[no-untyped-def]
    probe.reset()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        app.processEvents()
        time.sleep(0.001)
    return probe.summary()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--resolution", default="960x540")
    p.add_argument("--fps", type=float, default=15.0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()

    from PySide6 import QtWidgets

    from dvstear.app.activities import PlaybackActivity
    from dvstear.app.engine import Engine
    from dvstear.app.window import MainWindow
    from dvstear.backends import SourceConfig
    from dvstear.sim.endoscope import parse_resolution

    demo = _demonstration(args)
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(["bench"])
    cfg = SourceConfig(resolution=parse_resolution(args.resolution), video_fps=args.fps, realtime=True)
    engine = Engine("sim", cfg, oracle=True)
    win = MainWindow(engine)
    win.resize(1600, 1000)
    win.show()
    baseline = _probe(app, win.probe, min(5.0, args.seconds))  # the window alone (nothing running)
    win.probe.reset()
    engine.start()  # the twin opened (its plan, its renderer), then a playback (a compositor) started
    fut = engine.call(lambda: engine.add(PlaybackActivity(demo)))
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120:
        app.processEvents()
        snap = engine.snapshot()
        if fut.done() and snap is not None and snap.status["activities"].get("playback", {}).get("composited", 0) > 0:
            break
        time.sleep(0.001)
    starting = win.probe.summary()
    f0 = engine.frames
    t1 = time.monotonic()
    loaded = _probe(app, win.probe, args.seconds)
    fps = (engine.frames - f0) / (time.monotonic() - t1)
    status = engine.snapshot().status  # type: ignore[union-attr]
    pb = status["activities"].get("playback", {})
    win.close()
    shot = subprocess.run(
        [
            sys.executable,
            "-m",
            "dvstear.cli.main",
            "app",
            "--source",
            "sim",
            "--play",
            str(demo),
            "--resolution",
            args.resolution,
        ]
        + ["--fps", str(args.fps), "--screenshot", "/tmp/dvstear-bench-app.png", "--after", "1"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    startup = json.loads(shot.stdout)["startup_s"] if shot.returncode == 0 else float("nan")
    doc = {
        "machine": f"{platform.node()} ({os.cpu_count()} cores)",
        "resolution": args.resolution,
        "fps": args.fps,
        "seconds": args.seconds,
        "ui_latency_idle_ms": baseline,
        "ui_latency_playing_ms": loaded,
        "ui_latency_starting_ms": starting,
        "p99_ratio_to_idle": loaded["p99_ms"] / max(baseline["p99_ms"], 1e-3),
        "engine_frames_per_s": fps,
        "composited": pb.get("composited"),
        "engine_loop_ms_median": status["engine"]["loop_ms_median"],
        "startup_s": startup,
    }
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        b, lo = baseline, loaded

        def line(d: dict) -> str:
            return f"{d['median_ms']:.2f} ms median, {d['p99_ms']:.2f} ms p99, {d['max_ms']:.1f} ms max late"

        print(f"UI event loop, idle:    {line(b)}")
        print(
            f"UI event loop, playing: {line(lo)} ({doc['p99_ratio_to_idle']:.1f}x the idle p99); "
            f"twin {args.resolution} @ {args.fps:g} Hz live, ghosts composited"
        )
        print(f"UI event loop while the twin and a playback start: {line(starting)}")
        print(f"engine: {fps:.1f} stereo frames/s shown; loop {doc['engine_loop_ms_median']:.1f} ms median")
        print(f"start-up (process start to the window shown): {startup:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
