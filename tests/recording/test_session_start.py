"""A recording started by a pedal tap that its reader sees late keeps every sample after the tap."""

from __future__ import annotations

import numpy as np

from dvstear.backends import SourceConfig, open_sources
from dvstear.recording.reader import read_recording
from dvstear.recording.session import RecordingSession
from dvstear.sim.oracle import oracle_calibration


def test_samples_after_a_start_tap_read_late_are_recorded_not_dropped(tmp_path):
    cfg = SourceConfig(resolution=(640, 360), video_fps=15.0, twin_overrides={"script": ("touch", "PSM1", ())})
    with open_sources("sim", cfg) as src:
        cal = oracle_calibration(src.twin, src.robot, src.require_video(), src.psms)
        session = RecordingSession(src, cal, tmp_path / "late", duration_s=60, pedal_control="camera", collision=False)
        tap = src.robot.tap("camera")
        src.robot.clock.advance(3_000_000_000)  # the reader was busy for 3 s (a registration, a GL start)
        start = None
        while start is None:
            start = session.poll_start(timeout_s=0.0)
        assert start == tap
        session.open(start)
        for _ in range(20):
            session.step(timeout_s=0.05)
        session.stop_requested = True
        summary = session.close()
    rec = read_recording(summary.mcap)
    s = rec.stamps["/PSM1/measured_cp"]
    assert s[0] - start <= 10_000_000, "the first sample is the one after the tap, not 3 s later"
    assert np.all(np.diff(s) == 10_000_000) and not rec.gaps
    assert [x["name"] for x in rec.segments] == ["start"]  # stopped before an end tap: no end mark


def test_a_recording_shorter_than_asked_says_why(tmp_path):
    """The source's first 2 s never reach the recorder (a publisher that started late, a reader busy
    after the start): the 3 s recording covers 1 s, and says so, per arm, in its summary and metadata."""
    cfg = SourceConfig(resolution=(640, 360), video_fps=15.0)
    with open_sources("sim", cfg) as src:
        cal = oracle_calibration(src.twin, src.robot, src.require_video(), src.psms)
        session = RecordingSession(src, cal, tmp_path / "short", duration_s=3.0, collision=False)
        start = src.robot.clock.now_ns()
        session.open(start)
        src.robot.clock.advance(2_000_000_000)
        src.robot.read(timeout_s=0.0)  # the first 2 s, lost before the recorder saw them
        while not session.done:
            session.step(timeout_s=0.05)
        summary = session.close()
    assert {s.split(":")[0] for s in summary.shortfalls} == {"ECM", "PSM1", "PSM3"}
    assert all("of the 3.0 s asked: its first valid sample came 2.0 s after the start" in s for s in summary.shortfalls)
    assert read_recording(summary.mcap).metadata["shortfall"] == summary.shortfalls


def test_a_recording_as_long_as_asked_says_nothing(tmp_path):
    cfg = SourceConfig(resolution=(640, 360), video_fps=15.0)
    with open_sources("sim", cfg) as src:
        cal = oracle_calibration(src.twin, src.robot, src.require_video(), src.psms)
        summary = RecordingSession(src, cal, tmp_path / "full", duration_s=2.0, collision=False).run()
    assert summary.shortfalls == []
    assert "shortfall" not in read_recording(summary.mcap).metadata
