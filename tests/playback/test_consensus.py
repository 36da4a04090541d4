"""A consensus of three twin demonstrations (expert runs on robots of different seeds)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from dvstear.cli.main import main

# the demonstrations are recorded once per worker: keep this module's tests on one
pytestmark = pytest.mark.xdist_group("consensus")


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("consensus")
    out = []
    for seed in (1, 2, 3):
        path = root / f"e{seed}"
        cmd = [sys.executable, "-m", "dvstear.cli.main", "record", "--source", "sim", "--oracle", "--seed", str(seed)]
        cmd += ["--resolution", "320x180", "--pedal-control", "camera", "--duration", "600", "--out", str(path)]
        subprocess.run(cmd, check=True, capture_output=True, timeout=600)
        out.append(path / f"{path.name}.mcap")
    return root, out


@pytest.mark.slow
def test_consensus_of_three_demonstrations(demos, capsys):
    from mcap.reader import make_reader

    from dvstear.recording.reader import read_recording

    root, inputs = demos
    assert main(["consensus", *map(str, inputs), "--out", str(root / "mean.mcap"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    mcap = root / "mean" / "mean.mcap"
    assert doc["consensus"] == str(mcap)
    # an independent MCAP reader opens it: /PSM1/task_cp at the inputs' rate over the aligned duration
    with mcap.open("rb") as f:
        stamps = [m.log_time for _s, ch, m in make_reader(f).iter_messages(topics=["/PSM1/task_cp"])]
    dt = np.diff(stamps) * 1e-9
    assert abs(np.median(dt) - 0.01) < 1e-6 and abs(len(stamps) / 100.0 - doc["duration_s"]) < 0.05
    assert min(doc["input_durations_s"]) - 0.5 <= doc["duration_s"] <= max(doc["input_durations_s"]) + 0.5
    # dvstear info opens it; it plays as a normal recording (its segments, its spread beside it)
    assert main(["info", str(mcap)]) == 0
    rec = read_recording(mcap)
    assert [s["name"] for s in rec.segments] == ["start", "half_way", "end"]
    assert rec.metadata["consensus"]["inputs"] == [str(p) for p in inputs]
    spread = rec.joints["/PSM1/consensus_spread"]
    assert rec.joint_names["/PSM1/consensus_spread"] == ["position_mm", "rotation_deg", "jaw_rad"]
    from dvstear.playback.trajectory import GhostTrajectory

    traj = GhostTrajectory.from_recording(rec)
    assert traj.psms == ("PSM1", "PSM3") and abs(traj.duration_ns * 1e-9 - doc["duration_s"]) < 0.05
    # smoother than each input (RMS jerk of the tip, m/s^3)
    for psm in ("PSM1", "PSM3"):
        j = doc["jerk_rms"][psm]
        assert j["consensus"] < 0.8 * min(j["inputs"]), j
    # inside the inputs' spread: each consensus tip is near every input's path (nearest point, mm),
    # within twice the inputs' spread at that sample and a millimetre, for 99 % of the samples
    c = rec.poses["/PSM1/task_cp"][:, :3, 3]
    ok = np.ones(len(c), dtype=bool)
    for p in inputs:
        tip = read_recording(p).poses["/PSM1/task_cp"][::5, :3, 3]
        near = np.array([np.min(np.linalg.norm(tip - x, axis=1)) for x in c[::10]]) * 1e3
        ok[::10] &= near <= 2.0 * spread[::10, 0] + 1.0
    assert ok[::10].mean() >= 0.99, ok[::10].mean()


@pytest.mark.slow
def test_consensus_refuses_what_cannot_be_averaged(demos, capsys, tmp_path):
    _root, inputs = demos
    with pytest.raises(SystemExit):
        main(["consensus", str(inputs[0]), "--out", str(tmp_path / "one.mcap")])  # one recording
    assert "at least two" in capsys.readouterr().err


def _retimed(rec, out, warp):
    """``rec``'s tool streams and marks written again with each stamp t moved to ``warp(t)`` (seconds
    from the start): the same demonstration at another, known pace."""
    from dvstear.recording.writer import RecordingWriter

    t0 = int(rec.metadata["start_ns"])

    def at(st):
        return (t0 + np.asarray(warp((np.asarray(st) - t0) * 1e-9)) * 1e9).astype(np.int64)

    psms = ("PSM1", "PSM3")
    w = RecordingWriter(out, psms, dict(rec.metadata))
    try:
        for p in psms:
            for topic in (f"/{p}/task_cp",):
                for t, T in zip(at(rec.stamps[topic]), rec.poses[topic], strict=True):
                    w.write_pose(topic, int(t), T, "task")
            for topic in (f"/{p}/measured_js", f"/{p}/jaw/measured_js"):
                names = tuple(rec.joint_names[topic])
                for t, q in zip(at(rec.stamps[topic]), rec.joints[topic], strict=True):
                    w.write_joints(topic, int(t), names, q)
        for seg in rec.segments:
            stamp = int(at([seg["stamp_ns"]])[0])
            w.write_json("/dvstear/segments", stamp, {"name": seg["name"], "stamp_ns": stamp})
    finally:
        w.close()
    return out / f"{out.name}.mcap"


@pytest.mark.slow
def test_consensus_of_demonstrations_at_different_paces(demos, tmp_path):
    """The same demonstrations at known, different paces (one 20 % slower throughout, one slow in its
    first half and fast in its second): the time warping aligns them. The consensus lasts as long as
    the inputs on average, its half-way mark falls between theirs, and it is smoother than each."""
    from dvstear.playback.consensus import consensus, jerk_rms
    from dvstear.recording.reader import read_recording

    _root, inputs = demos
    base = [read_recording(p) for p in inputs]
    slow = _retimed(base[1], tmp_path / "slow", lambda u: u / 0.8)
    bent = _retimed(base[2], tmp_path / "bent", lambda u: u + 3.0 * np.sin(np.pi * np.clip(u / 43.0, 0, 1)))
    recs = [base[0], read_recording(slow), read_recording(bent)]
    c = consensus(recs)
    durations = c.durations_s
    assert max(durations) - min(durations) > 5.0  # really different paces
    assert abs(c.duration_s - np.mean(durations)) < 1.0, (c.duration_s, durations)
    half = dict(c.segments)["half_way"]
    marks = []
    for r in recs:
        seg = {s["name"]: s["stamp_ns"] for s in r.segments}
        marks.append((seg["half_way"] - seg["start"]) * 1e-9)
    assert min(marks) - 0.5 <= half <= max(marks) + 0.5, (half, marks)
    for psm in c.psms:
        jc = jerk_rms(c.s_T_psm[psm][:, :3, 3], c.rate_hz)
        assert all(jc < jerk_rms(r.s_T_psm(psm)[1][:, :3, 3], 100.0) for r in recs)
    # aligned: the same motion, millimetres apart (unaligned, the paces would put them centimetres apart)
    assert c.spread["PSM1"][:, 0].mean() < 5.0, c.spread["PSM1"][:, 0].mean()


@pytest.mark.slow
def test_the_spread_tube_is_drawn_where_the_tips_go_and_as_wide_as_the_spread(demos):
    """The consensus's spread drawn along the tip path: pixels change along the projected path (and
    nowhere far from it), and a spread ten times wider covers several times more of the image. A
    recording that is not a consensus is refused with a message."""
    from dvstear.camera.model import CameraModel
    from dvstear.errors import DvstearError
    from dvstear.playback.spread import SpreadTube
    from dvstear.playback.trajectory import GhostTrajectory
    from dvstear.recording.reader import read_recording

    root, inputs = demos
    mean = root / "mean" / "mean.mcap"  # written by the first test of this module (same worker)
    if not mean.is_file():
        assert main(["consensus", *map(str, inputs), "--out", str(root / "mean.mcap")]) == 0
    rec = read_recording(mean)
    traj = GhostTrajectory.from_recording(rec)
    cam = CameraModel(640, 360, np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]]), np.zeros(5))
    c_T_s = np.eye(4)
    c_T_s[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down at the task from 25 cm
    c_T_s[2, 3] = 0.25
    t = traj.start_ns + (traj.end_ns - traj.start_ns) // 3

    def covered(tube):
        imgs = (np.full((360, 640, 3), 90, np.uint8), np.full((360, 640, 3), 90, np.uint8))
        tube.draw(imgs, (c_T_s, c_T_s), (cam, cam), t)
        return np.any(imgs[0] != 90, axis=2)

    tube = SpreadTube(rec, traj)
    mask = covered(tube)
    assert mask.sum() > 100
    tips, radius = tube.path("PSM1", t)
    px = cam.project(tips @ c_T_s[:3, :3].T + c_T_s[:3, 3])
    ys, xs = np.nonzero(mask)
    near = np.min(np.hypot(xs[:, None] - px[None, :, 0], ys[:, None] - px[None, :, 1]), axis=1)
    others = tube.path("PSM3", t)[0]
    px3 = cam.project(others @ c_T_s[:3, :3].T + c_T_s[:3, 3])
    near3 = np.min(np.hypot(xs[:, None] - px3[None, :, 0], ys[:, None] - px3[None, :, 1]), axis=1)
    widest = 2 * radius.max() * 500.0 / 0.2
    assert np.all(np.minimum(near, near3) <= widest + 3)
    wide = SpreadTube(rec, traj)
    wide.spread = {p: (st, r * 10.0) for p, (st, r) in tube.spread.items()}
    assert covered(wide).sum() > 3 * mask.sum()
    with pytest.raises(DvstearError, match="consensus"):
        SpreadTube(read_recording(inputs[0]), GhostTrajectory.from_recording(read_recording(inputs[0])))
