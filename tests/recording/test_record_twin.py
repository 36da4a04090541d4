"""Recording the scripted expert on the twin: accuracy against ground truth and across setups."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.geometry import PoseSeries, rotation_angle_between
from dvstear.recording.reader import read_recording
from dvstear.recording.recorder import Recorder, recording_metadata
from dvstear.recording.writer import RecordingWriter
from dvstear.sim import DVRKTwin, EcmMove, ErrorModel, SimRobotSource, SimVideoSource
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.oracle import oracle_calibration
from dvstear.sources import ManualClock


def record(tmp_path, task="wire-chaser", setup="A", seconds=4.0, start_s=8.0, ecm_moves=(), name="rec", errors="rigid"):
    """A recording made with the oracle calibration: tests of the recording pipeline's algebra use the
    rigid error profile, which the oracle's rigid correction removes (the realistic profile's figures
    are the evaluation's, with estimated calibrations: tests/eval)."""
    twin = DVRKTwin(
        task=task,
        setup=setup,
        endoscope=EndoscopeConfig(width=640, height=360),
        ecm_moves=ecm_moves,
        error_model=ErrorModel.profile(errors),
    )
    clock = ManualClock(twin.epoch_ns + int(start_s * 1e9))
    with SimRobotSource(twin, clock=clock) as robot, SimVideoSource(twin, clock=clock) as video:
        cal = oracle_calibration(twin, robot, video, twin.psm_names)
        start = clock.now_ns()
        meta = recording_metadata(cal, twin.task.raw, {}, twin.setup.name, start)
        writer = RecordingWriter(tmp_path / name, twin.psm_names, meta)
        rec = Recorder(robot, writer, cal, twin.task.name, twin.psm_names)
        while clock.now_ns() < start + int(seconds * 1e9):
            rec.step(0.05)
        rec.close()
    return twin, read_recording(tmp_path / name)


def table_i(twin, recording, psm):
    truth = twin.evaluation()
    stamps, poses = recording.s_T_psm(psm)
    true = truth.s_T_psm_many(psm, stamps)
    d = np.abs(poses[:, :3, 3] - true[:, :3, 3]) * 1e3
    ang = np.degrees([rotation_angle_between(a, b) for a, b in zip(poses, true, strict=True)])
    return d, np.linalg.norm(d, axis=1), np.array(ang)


@pytest.mark.slow
@pytest.mark.parametrize("task", ["wire-chaser", "pick-and-place"])
def test_recorded_task_frame_pose_against_truth(tmp_path, task, capsys):
    twin, recording = record(tmp_path, task=task)
    for psm in twin.psm_names:
        axes, l2, ang = table_i(twin, recording, psm)
        with capsys.disabled():
            print(
                f"\n{task} {psm}: |x|,|y|,|z| {axes.mean(0).round(2)} mm, L2 {l2.mean():.2f} +- {l2.std():.2f} mm, "
                f"angle {ang.mean():.2f} +- {ang.std():.2f} deg over {len(l2)} samples"
            )
        # what remains is the instrument's sag and cable stretch (the API correction is rigid)
        assert l2.mean() < 2.0 and l2.max() < 3.0
        assert ang.mean() < 3.0
        stamps, _ = recording.s_T_psm(psm)
        assert len(stamps) >= 400 and np.all(np.diff(stamps) == 10_000_000)  # 4 s at 100 Hz, none lost
    assert recording.gaps == [] and not recording.truncated


@pytest.mark.slow
def test_same_demonstration_in_three_setups_agrees(tmp_path):
    trajectories = []
    move = (EcmMove(9.0, 1.5, (0.08, -0.05, 0.01, 0.15)),)  # the ECM is moved during setup B's recording
    for setup, moves in (("A", ()), ("B", move), ("C", ())):
        _twin, recording = record(tmp_path, setup=setup, ecm_moves=moves, name=f"rec_{setup}")
        stamps, poses = recording.s_T_psm("PSM1")
        trajectories.append(PoseSeries(stamps - stamps[0], poses))
    t = np.arange(0, 3_900_000_000, 50_000_000)
    ref = trajectories[0].at(t)
    for other in trajectories[1:]:
        got = other.at(t)
        d = np.linalg.norm(got[:, :3, 3] - ref[:, :3, 3], axis=1) * 1e3
        assert d.mean() < 2.5 and d.max() < 4.0, d.max()  # within the calibration error
