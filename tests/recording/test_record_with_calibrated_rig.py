"""The whole pipeline on the twin: calibrate (rig), register, record; the recording against the truth."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.calibration.session import session_calibration
from dvstear.geometry import rotation_angle_between
from dvstear.recording.reader import read_recording
from dvstear.recording.recorder import Recorder, recording_metadata
from dvstear.recording.writer import RecordingWriter
from dvstear.sim import DVRKTwin, SimRobotSource, SimVideoSource
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sources import ManualClock


@pytest.mark.slow
@pytest.mark.xdist_group("twin-calibration-A")  # one worker computes the calibration for both
def test_recording_with_the_estimated_calibration(twin_calibration_a, tmp_path, capsys):
    _report, rig = twin_calibration_a
    twin = DVRKTwin(task="wire-chaser", setup="A", endoscope=EndoscopeConfig(width=640, height=360))
    clock = ManualClock(twin.epoch_ns + 2_000_000_000)
    with SimRobotSource(twin, clock=clock) as robot, SimVideoSource(twin, clock=clock) as video:
        cal, T_right = session_calibration(rig, robot, video, twin.task, twin.psm_names)
        start = clock.now_ns()
        writer = RecordingWriter(
            tmp_path / "rec", twin.psm_names, recording_metadata(cal, twin.task.raw, {}, "A", start, T_right)
        )
        rec = Recorder(robot, writer, cal, twin.task.name, twin.psm_names)
        while clock.now_ns() < start + 20_000_000_000:
            rec.step(0.05)
        rec.close()
    recording = read_recording(tmp_path / "rec")
    truth = twin.evaluation()
    rows = []
    for psm in twin.psm_names:
        stamps, poses = recording.s_T_psm(psm)
        true = truth.s_T_psm_many(psm, stamps[::10])
        d = np.abs(poses[::10, :3, 3] - true[:, :3, 3]) * 1e3
        l2 = np.linalg.norm(d, axis=1)
        ang = np.degrees([rotation_angle_between(a, b) for a, b in zip(poses[::10], true, strict=True)])
        rows.append(
            f"{psm}: |x|,|y|,|z| {d.mean(0).round(2)} mm, L2 {l2.mean():.2f} +- {l2.std():.2f} mm, "
            f"angle {ang.mean():.2f} +- {ang.std():.2f} deg ({len(stamps)} samples)"
        )
        # consistent with the calibration errors: the touches measure positions, so the wrist's offsets
        # and cable stretch stay in the orientation (measured 2.2 mm and 4.25 deg on one PSM of this robot)
        assert l2.mean() < 3.0 and ang.mean() < 5.0
    with capsys.disabled():
        print("\nTable I on the twin (estimated rig):\n  " + "\n  ".join(rows))
