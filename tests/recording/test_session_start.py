"""A recording started by a pedal tap that its reader sees late keeps every sample after the tap."""

from __future__ import annotations

import numpy as np

from dvstear.recording.reader import read_recording
from dvstear.recording.session import RecordingSession
from dvstear.sim.oracle import oracle_calibration
from dvstear.sources.factory import SourceConfig, open_sources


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
