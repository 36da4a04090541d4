"""The twin behind the source interfaces: 100 Hz robot data, 30 Hz video, console buttons."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.sim import DVRKTwin, EcmMove, SimRobotSource, SimVideoSource
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sources import ArmState, ButtonEvent, ManualClock, MonotonicClock, SourceError


def test_robot_source_at_100_hz_deterministic():
    twin = DVRKTwin(task="wire-chaser", setup="A")
    clock = ManualClock(twin.epoch_ns)
    with SimRobotSource(twin, clock=clock) as src:
        assert src.arms == ("ECM", "PSM1", "PSM3")
        messages = []
        for _ in range(5):
            clock.advance(100_000_000)  # simulated time: 0.1 s per read
            messages += src.read(timeout_s=0.1)
        arms = [m for m in messages if isinstance(m, ArmState)]
        buttons = [m for m in messages if isinstance(m, ButtonEvent)]
        psm1 = [m for m in arms if m.arm == "PSM1"]
        assert len(psm1) >= 50
        stamps = np.array([m.stamp_ns for m in psm1])
        assert np.all(np.diff(stamps) == 10_000_000)
        assert psm1[0].joint_names == ("yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw")
        assert psm1[0].jaw is not None and psm1[0].valid
        ecm = [m for m in arms if m.arm == "ECM"]
        assert ecm[0].joint_names == ("yaw", "pitch", "insertion", "roll") and ecm[0].jaw is None
        assert any(b.button == "operator_present" and b.state == 1 for b in buttons)
        assert src.button("operator_present") == 1
        assert src.latest("PSM1").stamp_ns == stamps[-1]
        # the same twin replayed gives the same messages
    with SimRobotSource(DVRKTwin(task="wire-chaser", setup="A")) as again:
        first = [m for m in again.read(timeout_s=0.1) if isinstance(m, ArmState) and m.arm == "PSM1"]
        np.testing.assert_array_equal(first[0].measured_cp, psm1[0].measured_cp)


def test_clutch_and_camera_pedals_come_through():
    twin = DVRKTwin(task="wire-chaser", setup="A", ecm_moves=(EcmMove(2.0, 1.0, (0.05, 0.0, 0.0, 0.0)),))
    clock = ManualClock(twin.epoch_ns)
    with SimRobotSource(twin, clock=clock) as src:
        clock.set(twin.epoch_ns + 14_000_000_000)
        events = [m for m in src.read() if isinstance(m, ButtonEvent)]
    names = [(e.button, e.state) for e in events]
    assert ("camera", 1) in names and ("camera", 0) in names and ("clutch", 1) in names


def test_read_requires_start():
    src = SimRobotSource(DVRKTwin(task="wire-chaser", setup="A"))
    with pytest.raises(SourceError, match="not started"):
        src.read()


def test_real_time_mode_stamps_on_the_live_clock():
    twin = DVRKTwin(task="wire-chaser", setup="A")
    clock = MonotonicClock()
    before = clock.now_ns()
    with SimRobotSource(twin, clock=clock) as src:
        got = []
        for _ in range(3):
            got += [m for m in src.read(timeout_s=0.05) if isinstance(m, ArmState)]
        now = clock.now_ns()
    assert got, "data arrive in real time"
    assert all(m.stamp_ns <= now for m in got)
    assert got[0].stamp_ns >= before - 10_000_000, "stamped on the live clock, from when the run started"


def test_video_source_at_30_hz():
    twin = DVRKTwin(task="pick-and-place", setup="A", endoscope=EndoscopeConfig(width=640, height=360))
    with SimVideoSource(twin) as video:
        left, _right = video.cameras
        assert (left.width, left.height) == (640, 360)
        frames = [video.read(timeout_s=0.1) for _ in range(3)]
    assert all(f is not None for f in frames)
    stamps = [f.stamp_ns for f in frames]
    assert np.allclose(np.diff(stamps), 1e9 / 30, atol=1)
    assert frames[0].left.shape == (360, 640, 3) and frames[0].right.dtype == np.uint8
