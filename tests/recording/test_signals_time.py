"""Signals and time (issue 14): SIGTERM and SIGINT close a recording cleanly and say what was saved;
a second signal exits at once with the file readable; a recording holds exactly its own span; the
twin's collision sensor keeps 100 Hz in the twin's time however fast the twin runs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dvstear.recording.reader import read_recording


def _start_recording(out, *extra):
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dvstear.cli.main",
            "record",
            "--source",
            "sim",
            "--oracle",
            "--duration",
            "60",
            "--realtime",
            "--resolution",
            "320x180",  # registration is all that needs the video: small frames, quick start
            "--out",
            str(out),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_progress(proc, seconds=2.0, deadline_s=180.0):
    """Read the recorder's progress lines until it says ``seconds`` are on disk."""
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("recorded up to") and float(line.split("(")[1].split()[0]) >= seconds:
            return
    raise AssertionError("the recorder never reported progress")


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143)])  # SIGINT: the same handler, tested below
def test_a_signal_closes_the_recording_and_says_where(tmp_path, sig, code):
    out = tmp_path / "run.mcap"
    proc = _start_recording(out)
    _wait_for_progress(proc)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    name = signal.Signals(sig).name
    assert f"{name}: stopping cleanly" in stderr
    assert f"stopped by {name}" in stdout and str(tmp_path / "run" / "run.mcap") in stdout
    rec = read_recording(out, warn=False)
    assert not rec.truncated and not rec.damaged  # closed properly
    assert [s["name"] for s in rec.segments][-1] == "end"
    assert len(rec.stamps["/PSM1/task_cp"]) >= 150


def test_a_second_signal_exits_at_once_and_the_file_is_still_readable(tmp_path):
    out = tmp_path / "run.mcap"
    proc = _start_recording(out)
    _wait_for_progress(proc)
    proc.send_signal(signal.SIGTERM)
    proc.send_signal(signal.SIGTERM)
    _stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode in (143, -signal.SIGTERM), stderr
    rec = read_recording(out, warn=False)
    assert len(rec.stamps["/PSM1/task_cp"]) >= 100
    assert rec.metadata  # readable up to its last flushed chunk


def test_a_realtime_recording_holds_exactly_its_own_span(tmp_path):
    """The defect: an 8 s realtime recording held 12.25 s (samples queued during the registration)
    and 10 ms "stale" gaps on every arm although the samples were continuous."""
    from dvstear.cli.main import main

    out = tmp_path / "rt.mcap"
    args = ["record", "--source", "sim", "--oracle", "--duration", "3", "--realtime", "--resolution", "320x180"]
    assert main([*args, "--out", str(out)]) == 0
    rec = read_recording(out, warn=False)
    start = rec.metadata["start_ns"]
    for topic in ("/ECM/measured_cp", "/PSM1/task_cp", "/PSM3/measured_js"):
        st = rec.stamps[topic]
        assert st[0] >= start, f"{topic}: a sample from before the recording started"
        assert (st[-1] - st[0]) * 1e-9 < 3.2
        assert np.all(np.diff(st) <= 20_000_000) or any(g["stream"] in (topic, topic.split("/")[1]) for g in rec.gaps)
    assert not [g for g in rec.gaps if "stale" in g["reason"] and g["end_ns"] - g["start_ns"] <= 100_000_000]


def test_the_twins_collision_sensor_follows_the_twins_clock(tmp_path):
    """The twin runs faster than real time here: /collision is still one sample per 10 ms of its time,
    over the whole recording (the defect: 3 to 27 Hz with holes of 250 ms)."""
    from dvstear.cli.main import main

    out = tmp_path / "fast.mcap"
    args = ["record", "--source", "sim", "--oracle", "--duration", "3", "--resolution", "320x180"]
    assert main([*args, "--out", str(out)]) == 0
    rec = read_recording(out, warn=False)
    st = rec.stamps["/collision"]
    psm = rec.stamps["/PSM1/task_cp"]
    assert len(st) >= 290 and np.all(np.diff(st) > 0)
    # no hole longer than the stale limit without a gap (one late tick at the very end was seen once)
    assert np.max(np.diff(st)) <= 100_000_000 or any(g["stream"] == "collision" for g in rec.gaps)
    assert st[0] - psm[0] <= 50_000_000 and psm[-1] - st[-1] <= 50_000_000


def test_a_collision_stream_that_really_stops_is_a_gap():
    """On the twin's clock: lines that are only late are no gap; ticks the device never sent are one."""
    from dvstear.recording.collision_sensor import CollisionSensor
    from dvstear.sim.collision import SerialCollisionEmitter
    from dvstear.sources import ManualClock

    clock = ManualClock(10_000_000_000)
    with SerialCollisionEmitter(lambda _t: False, clock=clock.now_ns) as emitter:
        sensor = CollisionSensor(emitter.port, now_ns=clock.now_ns, millis_on_clock=True).start()
        try:
            deadline = time.monotonic() + 30
            while not sensor.connected and time.monotonic() < deadline:
                time.sleep(0.01)
            assert sensor.connected
            for _ in range(50):  # 0.5 s of twin time, as fast as it goes
                clock.advance(10_000_000)
            # the twin leaps 3 s ahead at once: the emulated Arduino sends 2 s of ticks at most
            clock.advance(3_000_000_000)
            target = clock.now_ns() - 10_000_000
            while sensor.last_ns < target and time.monotonic() < deadline:
                time.sleep(0.01)
            events = []
            while not sensor.events.empty():
                events.append(sensor.events.get_nowait())
        finally:
            sensor.stop()
    holes = [e for e in events if e[0] == "hole"]
    assert len(holes) == 1, events
    _, start, end = holes[0]
    # the emulator sent 2 s of ticks from wherever it was (the 0.5 s steps may or may not have been
    # seen one by one), then jumped to the clock: a hole of 1 to 1.5 s ending there
    assert int(end) == 13_500_000_000 and 0.99e9 <= int(end) - start <= 1.51e9
    assert not [e for e in events if e[0] == "disconnected"]
    stamps = [s.stamp_ns for s in sensor.drain()]
    assert np.all(np.diff(stamps) > 0) and len(stamps) >= 200


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_stop_on_signals_asks_the_loop_to_stop_and_restores_the_handlers(sig):
    from dvstear.signals import stop_on_signals

    asked = []
    before = signal.getsignal(sig)
    messages = []
    with stop_on_signals(lambda: asked.append(True), say=messages.append) as state:
        os.kill(os.getpid(), sig)
        deadline = time.monotonic() + 10
        while not asked and time.monotonic() < deadline:
            time.sleep(0.01)
    name = signal.Signals(sig).name
    assert asked == [True] and state.signal_name == name
    assert f"{name}: stopping cleanly" in messages[0]
    assert signal.getsignal(sig) is before
