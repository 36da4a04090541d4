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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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
    """On the twin's clock: lines that are only late are no gap; ticks the device never sent are one.

    The device is a pty written by the test (the emulator itself never skips a tick now): 0.5 s of
    lines, held back and then sent at once (late, not missing), then a jump of its millis by 3 s."""
    import tty

    from dvstear.recording.collision_sensor import CollisionSensor
    from dvstear.sim.collision import BANNER, format_line
    from dvstear.sources import ManualClock

    clock = ManualClock(10_000_000_000)
    master, slave = os.openpty()
    tty.setraw(slave)
    sensor = CollisionSensor(os.ttyname(slave), now_ns=clock.now_ns, millis_on_clock=True).start()
    try:
        deadline = time.monotonic() + 30
        while not sensor.connected and time.monotonic() < deadline:  # (opening the port flushes it)
            os.write(master, (BANNER + "\r\n").encode() + format_line(10_000, False))
            time.sleep(0.05)
        assert sensor.connected
        clock.advance(500_000_000)
        os.write(master, b"".join(format_line(ms, False) for ms in range(10_010, 10_510, 10)))
        clock.advance(3_100_000_000)
        os.write(master, b"".join(format_line(ms, False) for ms in range(13_500, 13_600, 10)))
        while sensor.last_ns < 13_590_000_000 and time.monotonic() < deadline:
            time.sleep(0.01)
        events = []
        while not sensor.events.empty():
            events.append(sensor.events.get_nowait())
    finally:
        sensor.stop()
        os.close(master)
        os.close(slave)
    holes = [e for e in events if e[0] == "hole"]
    assert len(holes) == 1, events
    _, start, end = holes[0]
    assert start == 10_500_000_000 and int(end) == 13_500_000_000
    assert not [e for e in events if e[0] == "disconnected"]
    stamps = [s.stamp_ns for s in sensor.drain()]
    assert np.all(np.diff(stamps) > 0) and len(stamps) == 61  # 10.00 s once, 50 late, 10 after the hole


def test_the_emulated_sensor_never_blocks_when_nobody_reads():
    """The emulator writes without blocking (the defect: a full pty blocked its thread while it held
    the lock, and stopping it hung the recorder's close forever)."""
    from dvstear.sim.collision import SerialCollisionEmitter
    from dvstear.sources import ManualClock

    clock = ManualClock(1_000_000_000)
    emitter = SerialCollisionEmitter(lambda _t: True, clock=clock.now_ns).start()
    for _ in range(200):  # 20 s of the twin's time, far more than a pty holds, and nobody reads
        clock.advance(100_000_000)
        emitter.poke()
        time.sleep(0.002)
    done = []
    t = __import__("threading").Thread(target=lambda: (emitter.stop(), done.append(True)), daemon=True)
    t.start()
    t.join(timeout=20)
    assert done, "stopping the emulator hung"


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
