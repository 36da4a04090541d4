"""The operator app driven as a person would, against the twin (pytest-qt, Qt's offscreen platform).

The twin runs in simulated time here (as fast as it computes); every wait is a liveness bound, never
a rate. The twin's operator holds still (an empty touch script) where the pixels are compared, so
what changes on screen is what the controls changed.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from dvstear.app.activities import PlaybackActivity

from .conftest import wait_status

STILL = {"script": ("touch", "PSM1", ())}  # the twin's instruments still after 2 s


def _changed_px(a: np.ndarray, b: np.ndarray, level: int = 30) -> int:
    """Pixels whose colour changed by more than ``level`` in any channel (the twin's noise stays under 20)."""
    return int((np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=2) > level).sum())


def _demo(demo_quick):
    from dvstear.calibration.rig import Rig

    _doc, out = demo_quick
    return Rig(out / "rig"), out / "expert" / "expert.mcap"


@pytest.mark.slow
def test_recording_started_and_stopped_by_pedal_taps(make_app, qtbot, tmp_path):
    from dvstear.recording.reader import read_recording

    win, engine = make_app(oracle=True, recordings=tmp_path, **STILL)
    tab = win.recording
    win.tabs.setCurrentWidget(tab)
    tab.name.setText("by_pedal")
    tab.pedal.setCurrentIndex(0)  # the camera pedal
    tab.arm.click()
    qtbot.waitUntil(lambda: "waiting for a quick tap" in tab.state.text(), timeout=120_000)
    engine.call(lambda: engine.tap("camera")).result(30)  # the console's camera pedal, a quick tap
    wait_status(qtbot, win, lambda s: s["activities"].get("recording", {}).get("elapsed_s", 0) > 2.0)
    qtbot.waitUntil(lambda: tab.state.text().startswith("recording"), timeout=120_000)
    engine.call(lambda: engine.tap("camera")).result(30)  # half way
    wait_status(qtbot, win, lambda s: "half_way" in s["activities"].get("recording", {}).get("segments", []))
    engine.call(lambda: engine.tap("camera")).result(30)  # the end tap stops it
    qtbot.waitUntil(lambda: tab.table.rowCount() == 1, timeout=120_000)
    qtbot.waitUntil(lambda: "recording" not in engine.activities, timeout=120_000)  # the activity ended
    row = [tab.table.item(0, c).text() for c in range(tab.table.columnCount())]
    assert row[0] == "by_pedal.mcap" and row[1] == "wire-chaser" and row[4] == "0"
    assert row[5] == "start, half_way, end" and row[6].startswith("oracle")
    rec = read_recording(tmp_path / "by_pedal" / "by_pedal.mcap")
    assert [s["name"] for s in rec.segments] == ["start", "half_way", "end"]
    assert rec.metadata["oracle_calibration"] is True and rec.metadata["recorded_with"] == "dvstear app"
    assert len(rec.stamps["/PSM1/measured_cp"]) > 200 and not rec.gaps
    # the listing was read back from the file, and the playback screen offers it
    assert win.playback.recording.currentText().endswith("by_pedal.mcap")


@pytest.mark.slow
def test_closing_the_window_during_a_recording_closes_it_cleanly(make_app, qtbot, tmp_path):
    from dvstear.recording.reader import read_recording

    win, _engine = make_app(oracle=True, recordings=tmp_path, **STILL)
    win.recording.name.setText("closed_early")
    win.recording.pedal.setCurrentIndex(2)  # buttons only: starts now
    win.recording.arm.click()
    wait_status(qtbot, win, lambda s: s["activities"].get("recording", {}).get("elapsed_s", 0) > 1.0)
    win.close()  # the operator closes the app mid-recording
    rec = read_recording(tmp_path / "closed_early" / "closed_early.mcap")
    assert not rec.truncated and rec.loss() is None
    assert len(rec.stamps["/ECM/measured_cp"]) > 50


@pytest.mark.slow
def test_playback_controls_change_the_composited_pixels(make_app, qtbot, demo_quick):
    rig, expert = _demo(demo_quick)
    win, engine = make_app(rig=rig, **STILL)
    pb = win.playback
    pb.add_recording(str(expert))
    pb.play.click()
    wait_status(qtbot, win, lambda s: s["activities"].get("playback", {}).get("composited", 0) > 5)
    status = win.last_status["activities"]["playback"]
    assert status["psms"] == ["PSM1", "PSM3"] and not status["oracle"]
    assert [n for n, _ in status["segments"]] == ["start", "half_way", "end"]

    def frames_after(n: int = 3) -> np.ndarray:
        """The left eye as shown ``n`` frames after the engine's newest now (the UI may show an older one)."""
        seq = engine.snapshot().seq
        qtbot.waitUntil(lambda: win._seq >= seq + n, timeout=120_000)
        return win.view.arrays[0].copy()  # the left eye as shown

    def paused() -> None:
        wait_status(qtbot, win, lambda s: s["activities"]["playback"]["state"] == "paused")

    # into the task (the instruments over the board), then pause: the ghosts hold still
    pb.act(PlaybackActivity, lambda a: a.seek_fraction(0.3))
    pb.buttons["toggle_pause"].click()
    paused()
    a = frames_after()
    b = frames_after()
    assert _changed_px(a, b) < 150, "paused over a still scene: nothing moves (edges flicker with the joints' noise)"
    # hiding PSM1's ghost changes the pixels where it was
    pb.psm_boxes["PSM1"].setChecked(False)
    c = frames_after()
    assert _changed_px(b, c) > 3000  # PSM1's ghost covers about 12 000 px here
    pb.psm_boxes["PSM1"].setChecked(True)
    d = frames_after()
    assert _changed_px(b, d) < 150, "shown again: as before"
    # a stronger opacity changes the ghosts' pixels, not the rest
    pb.opacity.setValue(250)
    e = frames_after()
    assert _changed_px(d, e) > 300
    pb.opacity.setValue(100)
    # a step forward moves the ghosts (paused still)
    for _ in range(10):
        pb.buttons["step_forward"].click()
    f = frames_after()
    assert _changed_px(d, f) > 100
    # seeking to the end segment moves them more; the timeline shows where
    before = win.last_status["activities"]["playback"]["fraction"]
    pb.timeline.seek.emit(0.9)
    g = frames_after()
    assert _changed_px(f, g) > 300
    wait_status(qtbot, win, lambda s: abs(s["activities"]["playback"]["fraction"] - 0.9) < 0.02)
    qtbot.waitUntil(lambda: abs(pb.timeline.fraction - 0.9) < 0.02, timeout=120_000)  # the timeline shows it
    assert before < 0.5
    # a colour: the ghost's pixels change hue
    pb.set_colour("PSM1", (1.0, 0.0, 1.0))
    h = frames_after()
    assert _changed_px(g, h) > 100
    # speed and loop reach the clock
    pb.speed.setCurrentIndex(0)
    pb.loop.setChecked(True)
    wait_status(
        qtbot, win, lambda s: s["activities"]["playback"]["speed"] == 0.25 and s["activities"]["playback"]["loop"]
    )


def test_the_stereo_display_stream_runs_up_to_the_sink(tmp_path):
    """The dVRK's AR mode: the ghost layer alone on its colour key, raw frames through GStreamer. Here
    (Debian 12: GStreamer 1.22, no unixfdsink) the same pipeline ends in a file instead."""
    from dvstear.playback.gst import COLOR_KEY, GstArStreams, gstreamer_support, key_images

    support = gstreamer_support()
    if support.version is None:
        pytest.skip(f"GStreamer is not installed: {support.reason}")
    if support.version[:2] < (1, 24):
        assert not support.ok and "1.24" in support.reason
        with pytest.raises(Exception, match=r"1\.24"):
            GstArStreams(64, 48)
    out = GstArStreams(64, 48, 15, sink=f"filesink location={tmp_path}/{{eye}}.raw", check=False, block=True)
    for i in range(6):
        left, right = key_images(None, 64, 48)
        left[10:20, 10:20] = (200, 0, 0)  # a "ghost"
        out.write(i, left, right)
    out.close()
    frames = np.fromfile(tmp_path / "left.raw", np.uint8).reshape(-1, 48, 64, 3)
    assert frames.shape[0] == 6 and out.written == 6
    assert tuple(frames[-1, 0, 0]) == COLOR_KEY and tuple(frames[-1, 15, 15]) == (200, 0, 0)
    assert (tmp_path / "right.raw").stat().st_size == 6 * 64 * 48 * 3


@pytest.mark.slow
def test_app_screenshot_command(demo_quick, tmp_path):
    """``dvstear app --source sim --screenshot FILE --after S`` with a demonstration playing: the window
    (at least 1280x720) saved, exit 0, and the UI's event-loop latency measured while it played."""
    from PySide6 import QtGui

    rig, expert = _demo(demo_quick)
    shot = tmp_path / "app.png"
    cmd = [sys.executable, "-m", "dvstear.cli.main", "app", "--source", "sim", "--rig", str(rig.path)]
    cmd += ["--resolution", "640x360", "--play", str(expert), "--screenshot", str(shot), "--after", "3"]
    cmd += ["--recordings", str(tmp_path / "recordings")]
    env = {**__import__("os").environ, "QT_QPA_PLATFORM": "offscreen"}
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads(res.stdout)
    assert doc["saved"] and doc["size"][0] >= 1280 and doc["size"][1] >= 720
    assert doc["playback"]["composited"] > 0 and doc["playing_s"] >= 3
    assert doc["ui_latency_ms"]["samples"] > 0  # measured while it played (how often: the machine's)
    img = QtGui.QImage(str(shot))
    assert img.width() == doc["size"][0] and img.height() == doc["size"][1]
    assert doc["startup_s"] >= 0  # measured and reported (the figure is in BENCHMARKS.md), never a bound here


def test_a_bad_rig_is_said_and_nothing_starts(make_app, qtbot, tmp_path):
    """No rig on a robot-like setup (no oracle): the recording refuses with a clear message, nothing is written."""
    win, engine = make_app(oracle=False, recordings=tmp_path, **STILL)
    win.recording.name.setText("nope")
    win.recording.arm.click()
    qtbot.waitUntil(lambda: "no rig" in win.log.toPlainText(), timeout=120_000)
    assert "recording" not in engine.activities
    assert not (tmp_path / "nope").exists()


@pytest.mark.slow
def test_playback_starts_at_a_chosen_segment(make_app, qtbot, demo_quick):
    rig, expert = _demo(demo_quick)
    win, _engine = make_app(rig=rig, **STILL)
    pb = win.playback
    pb.start(str(expert))
    wait_status(qtbot, win, lambda s: s["activities"].get("playback", {}).get("composited", 0) > 2)
    qtbot.waitUntil(lambda: pb.segment.count() == 3, timeout=120_000)
    pb.segment.setCurrentText("half_way")
    pb.act(PlaybackActivity, lambda a: a.seek_segment("half_way"))
    st = wait_status(qtbot, win, lambda s: s["activities"]["playback"]["segment"] == "half_way")
    half = dict(st["activities"]["playback"]["segments"])["half_way"]
    assert st["activities"]["playback"]["fraction"] >= half - 0.01


@pytest.mark.slow
def test_the_calibration_wizard_gives_the_rig_calibrate_twin_gives(make_app, qtbot, tmp_path, twin_calibration_a):
    """The whole wizard on the twin (setup A, seed 0, 640x360, realistic errors), step by step as a
    person clicks it: intrinsics from the board held in view, hand-eye from the ECM's still poses, the
    API correction of PSM1 and PSM3 from fiducial touches. Fewer views, poses and touches than
    ``calibrate twin`` (the paper's 20 / 31+10 / 8+8) to keep the suite short; the rig it writes
    agrees with ``calibrate twin``'s within the noise of those counts."""
    from dvstear.calibration.rig import Rig
    from dvstear.geometry.transforms import transform_error

    _report, ref = twin_calibration_a
    # the endoscope at 10 fps: every frame of the session is rendered (the steps read the ones they
    # need), and the wizard's steps wait for still frames, not for a frame rate
    win, _engine = make_app(oracle=True, video_fps=10.0)
    cal = win.calibration
    win.tabs.setCurrentWidget(cal)
    cal.rig.setText(str(tmp_path / "rig"))
    cal.views.setValue(10)
    cal.poses.setValue(10)
    cal.test_poses.setValue(3)
    cal.touches.setValue(8)

    def run_step(row: int, name: str) -> str:
        cal.steps.setCurrentRow(row)
        cal.start.click()
        qtbot.waitUntil(lambda: name in cal.results and "verdict" in cal.results[name], timeout=600_000)
        return cal.results[name]["verdict"]

    verdicts = [
        run_step(0, "camera intrinsics"),
        run_step(1, "hand-eye"),
        run_step(2, "API correction PSM1"),
        run_step(3, "API correction PSM3"),
    ]
    assert all(v.endswith("good") for v in verdicts), verdicts
    assert "good" in cal.verdict.text()
    rig = Rig(tmp_path / "rig")
    for eye in ("left", "right"):
        a, b = rig.camera(eye), ref.camera(eye)
        assert abs(a.fx - b.fx) / b.fx < 0.005 and abs(a.cx - b.cx) < 2.0 and abs(a.cy - b.cy) < 2.0
        mm, rad = transform_error(rig.ecm_T_c(eye), ref.ecm_T_c(eye))
        assert mm * 1e3 < 3.0 and np.degrees(rad) < 1.5, (eye, mm * 1e3, np.degrees(rad))
    assert abs(np.linalg.norm(rig.lc_T_rc()[:3, 3]) - np.linalg.norm(ref.lc_T_rc()[:3, 3])) < 1e-4
    # the rigid API corrections move points of the task's workspace to within 2.5 mm of each other
    pts = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (0.08, 0.12)])
    for psm in ("PSM1", "PSM3"):
        Ta, Tb = rig.c_T_ck(psm, "left"), ref.c_T_ck(psm, "left")
        d = np.linalg.norm((pts @ Ta[:3, :3].T + Ta[:3, 3]) - (pts @ Tb[:3, :3].T + Tb[:3, 3]), axis=1)
        assert d.mean() * 1e3 < 2.5, (psm, d.mean() * 1e3)
    # the wizard's rig is the engine's from now on (registrations use it)
    qtbot.waitUntil(
        lambda: win.last_status is not None and win.last_status.get("rig") == str(rig.path), timeout=120_000
    )


def _study(tmp_path, demo_quick, break_first=False):
    import copy

    from dvstear.study.folder import Study
    from dvstear.study.simulate import QUICK_PROTOCOL

    protocol = copy.deepcopy(QUICK_PROTOCOL)
    phases = protocol["tasks"][0]["phases"]
    phases[1]["minutes"] = 0.05  # a 3 s break
    if break_first:
        phases.insert(0, phases.pop(1))
    study = Study.create(tmp_path / "study", [{"participant": f"P0{i}"} for i in (1, 2)], protocol, seed=3)
    _rig, expert = _demo(demo_quick)
    study.set_demonstration("wire-chaser", expert)
    return study


@pytest.mark.slow
def test_the_study_screen_runs_the_next_step(make_app, qtbot, tmp_path, demo_quick):
    """The next participant's next step as one button: a break's countdown (logged done), then an AR
    trial (the ghosts shown; the twin's participant starts it with the camera pedal) that the
    coordinator interrupts: logged interrupted, the recording complete up to there, the same trial next
    (its second attempt). A trial run to its end tap is ``tests/study/test_runner.py``'s."""
    from dvstear.recording.reader import read_recording

    study = _study(tmp_path, demo_quick, break_first=True)
    ar_pid = next(p for p in sorted(study.participants) if study.group(p) == "AR")
    win, _engine = make_app(oracle=True, study=study.path)
    tab = win.study
    win.tabs.setCurrentWidget(tab)
    tab.participant.setCurrentText(ar_pid)
    assert "a break" in tab.next_label.text()
    tab.run.click()  # the break: its countdown, then logged done
    qtbot.waitUntil(lambda: "WITH the expert's ghosts" in tab.next_label.text(), timeout=120_000)
    assert [e["event"] for e in study.events() if e.get("participant") == ar_pid][-1] == "break_done"
    qtbot.waitUntil(tab.run.isEnabled, timeout=120_000)
    tab.run.click()
    st = wait_status(qtbot, win, lambda s: s["activities"].get("trial", {}).get("elapsed_s", 0) > 2.0, 300)
    assert st["activities"]["trial"]["ar_shown"] and st["activities"]["trial"]["state"] == "recording"
    assert st["activities"]["trial"]["step"] == "wire-chaser/practice/01"
    qtbot.waitUntil(tab.interrupt.isEnabled, timeout=120_000)
    tab.interrupt.click()
    qtbot.waitUntil(lambda: "attempt 2" in tab.next_label.text(), timeout=120_000)
    events = [e for e in study.events() if e.get("participant") == ar_pid]
    assert [e["event"] for e in events][-2:] == ["trial_started", "trial_interrupted"]
    assert events[-1]["reason"] == "stopped by the coordinator"
    name = f"{ar_pid}_wire-chaser_practice_01"
    rec = read_recording(study.path / "trials" / name / f"{name}.mcap")
    assert rec.metadata["study"]["ar"] is True and rec.metadata["oracle_calibration"] is True
    assert rec.loss() is None and len(rec.stamps["/PSM1/measured_cp"]) > 100


def test_the_nasa_tlx_form(qtbot, tmp_path, demo_quick):
    """The questionnaire as the coordinator fills it: six ratings, one choice of every pair; stored raw and weighted."""
    from dvstear.app.tabs.study import TlxDialog
    from dvstear.study.tlx import PAIRS, SUBSCALES

    study = _study(tmp_path, demo_quick)
    dlg = TlxDialog("P01", "wire-chaser")
    qtbot.addWidget(dlg)
    assert dlg.answers() is None  # no pair chosen yet: OK says so and keeps the form open
    dlg._ok()
    assert "every pair" in dlg.note.text() and dlg.result() == 0
    for k, sub in enumerate(SUBSCALES):
        dlg.sliders[sub].setValue(10 * (k + 1))
    for ra, _rb, _pair in dlg.pairs:
        ra.setChecked(True)
    ratings, choices = dlg.answers()
    assert ratings == {s: 10.0 * (k + 1) for k, s in enumerate(SUBSCALES)} and choices == [a for a, _ in PAIRS]
    scores = study.record_tlx("P01", "wire-chaser", ratings, choices)
    assert scores["raw"] == pytest.approx(35.0)


@pytest.mark.slow
def test_choosing_the_task_sets_the_twin_up_for_it(make_app, qtbot):
    win, _engine = make_app(oracle=True)
    tab = win.recording
    tab.task.setCurrentText("pick-and-place")
    tab._set_task("pick-and-place")  # what choosing it in the list does
    wait_status(qtbot, win, lambda s: s["task"] == "pick-and-place")
    qtbot.waitUntil(lambda: "task: pick-and-place" in win.log.toPlainText(), timeout=120_000)


def test_on_a_manual_clock_simulated_time_stands_still_while_a_fit_runs():
    """While an activity waits on its fit, the engine reads no frame on a manual clock (the status
    still refreshes); once the fit is done, or on a live clock, the frames come as before."""
    import concurrent.futures
    import types

    from dvstear.app.engine import Activity, Engine, Snapshot
    from dvstear.backends import SourceConfig

    fit: concurrent.futures.Future = concurrent.futures.Future()

    class Fitting(Activity):
        def waiting_on(self):
            return fit

    engine = Engine("sim", SourceConfig(resolution=(320, 180)), oracle=True)
    clock = types.SimpleNamespace(live=False)
    engine.sources = types.SimpleNamespace(require_video=lambda: types.SimpleNamespace(clock=clock))
    engine.status = lambda: {"now": "fitting"}  # type: ignore[method-assign]
    img = np.zeros((2, 2, 3), np.uint8)
    engine._seq = 1
    engine._snapshot = Snapshot(1, 0, img, img, {})  # type: ignore[arg-type]
    engine.activities["calibration"] = Fitting()
    assert engine._hold_time() is True
    assert engine._snapshot.status == {"now": "fitting"} and engine._snapshot.seq > 1  # the status goes on
    clock.live = True
    assert engine._hold_time() is False  # a live camera's frames keep coming
    clock.live = False
    fit.set_result(None)
    assert engine._hold_time() is False  # done: time moves on
    engine.workers.shutdown()
