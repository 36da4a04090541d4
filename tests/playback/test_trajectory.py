"""Ghost trajectories from recordings: time sampling, gaps hidden, eq. 2 parts, no API correction."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.errors import DvstearError
from dvstear.geometry.interpolation import PoseSeries
from dvstear.playback.trajectory import GhostTrajectory, PsmTrack
from dvstear.sim import DVRKTwin


@pytest.fixture(scope="module")
def twin():
    return DVRKTwin(task="wire-chaser", setup="A", seed=0)


def _track(twin, psm, stamps, holes=()):
    truth = twin.evaluation()
    poses = truth.s_T_psm_many(psm, stamps)
    q = np.stack([truth.psm_joints(psm, int(t))[0] for t in stamps])
    jaw = np.array([truth.psm_joints(psm, int(t))[1] for t in stamps])
    return PsmTrack(psm, PoseSeries(stamps, poses), stamps, q[:, 4:6], stamps, jaw, twin.geometry[psm], list(holes))


def test_sampling_between_samples_matches_truth(twin):
    stamps = twin.epoch_ns + np.arange(0, 2_000_000_000, 10_000_000, dtype=np.int64)
    traj = GhostTrajectory({"PSM1": _track(twin, "PSM1", stamps)}, [])
    truth = twin.evaluation()
    for t in stamps[5:-5:17] + 3_333_333:
        pose = traj.s_T_psm("PSM1", int(t))
        assert np.linalg.norm(pose[:3, 3] - truth.s_T_psm("PSM1", int(t))[:3, 3]) < 2e-5  # 10 ms apart, smooth
        parts = traj.parts_s("PSM1", int(t))
        q, jaw = truth.psm_joints("PSM1", int(t))
        ref = twin.geometry["PSM1"].part_poses(truth.s_T_psm("PSM1", int(t)), q[4], q[5], jaw)
        assert np.abs(parts[1] - ref["body"]).max() < 1e-4


def test_gaps_and_range_hide_the_ghost(twin):
    stamps = twin.epoch_ns + np.arange(0, 2_000_000_000, 10_000_000, dtype=np.int64)
    hole = (int(stamps[50]), int(stamps[80]))
    cut = np.concatenate([stamps[:100], stamps[140:]])  # 400 ms without samples
    traj = GhostTrajectory({"PSM1": _track(twin, "PSM1", cut, [hole])}, [])
    assert traj.parts_s("PSM1", int(stamps[60])) is None  # recorded gap
    assert traj.parts_s("PSM1", int(stamps[120])) is None  # silent stretch
    assert traj.parts_s("PSM1", int(stamps[20])) is not None
    assert traj.parts_s("PSM1", int(stamps[0]) - 1) is None and traj.parts_s("PSM1", int(stamps[-1]) + 1) is None
    with pytest.raises(DvstearError):
        GhostTrajectory({}, [])


def test_from_recording_with_and_without_api_correction(tmp_path):
    from tests.recording.test_record_twin import record

    twin, rec = record(tmp_path, seconds=2.0, start_s=5.0)
    a = GhostTrajectory.from_recording(rec)
    b = GhostTrajectory.from_recording(rec, api_correction=False)
    assert a.psms == ("PSM1", "PSM3")
    t = (a.start_ns + a.end_ns) // 2
    truth = twin.evaluation()
    for psm in a.psms:
        err_a = np.linalg.norm(a.s_T_psm(psm, t)[:3, 3] - truth.s_T_psm(psm, t)[:3, 3])
        err_b = np.linalg.norm(b.s_T_psm(psm, t)[:3, 3] - truth.s_T_psm(psm, t)[:3, 3])
        assert err_a < 0.002 and err_b > 5 * err_a
    with pytest.raises(DvstearError, match="PSM2"):
        GhostTrajectory.from_recording(rec, psms=("PSM2",))
