"""Nothing lost, nothing invalid: gaps with reasons, SIGKILL, truncated and corrupted files."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dvstear.chain import TaskCalibration
from dvstear.recording.reader import read_recording
from dvstear.recording.recorder import Recorder
from dvstear.recording.writer import RecordingError, RecordingWriter
from dvstear.sources import ArmState, ManualClock, RobotSource

PSM_NAMES = ("yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw")


class ScriptedSource(RobotSource):
    """Hand-made console messages, including the bad ones a robot produces."""

    arms = ("ECM", "PSM1")

    def __init__(self, script):
        super().__init__()
        self._clock = ManualClock(0)
        self._script = list(script)  # (clock_ns, [messages])

    @property
    def clock(self):
        return self._clock

    def _read(self, timeout_s):
        if not self._script:
            self._clock.advance(int(timeout_s * 1e9))
            return []
        t, msgs = self._script.pop(0)
        self._clock.set(max(t, self._clock.now_ns()))
        return msgs

    def timing(self):
        return {}


def _pose(x=0.0):
    T = np.eye(4)
    T[0, 3] = x
    return T


def _tick(stamp, psm_pose=None, ecm_pose=None):
    psm_pose = _pose(0.01) if psm_pose is None else psm_pose
    ecm_pose = _pose() if ecm_pose is None else ecm_pose
    return [
        ArmState("ECM", stamp, ecm_pose, ("yaw", "pitch", "insertion", "roll"), np.zeros(4)),
        ArmState("PSM1", stamp, psm_pose, PSM_NAMES, np.zeros(6), 0.1),
    ]


def test_bad_samples_become_gaps_never_samples(tmp_path):
    ms = 1_000_000
    script = [(k * 10 * ms, _tick(k * 10 * ms)) for k in range(1, 11)]
    script += [(110 * ms, [ArmState("PSM1", 0, None, PSM_NAMES, np.zeros(6))])]  # stamp 0: invalid
    bad = _pose()
    bad[0, 0] = np.nan
    script += [(120 * ms, _tick(120 * ms, psm_pose=bad))]  # NaN pose
    skew = _pose()
    skew[:3, :3] *= 1.2
    script += [(130 * ms, _tick(130 * ms, psm_pose=skew))]  # not rigid
    script += [(k * 10 * ms, _tick(k * 10 * ms)) for k in range(14, 20)]
    script += [(800 * ms, [])]  # silence: 610 ms
    script += [(k * 10 * ms, _tick(k * 10 * ms)) for k in range(81, 90)]
    script += [(k * 10 * ms, _tick(k * 10 * ms)) for k in range(85, 87)]  # stamps going backwards
    cal = TaskCalibration(np.eye(4), np.eye(4), np.eye(4), np.eye(4), np.eye(4), {"PSM1": np.eye(4)})
    writer = RecordingWriter(tmp_path / "bad", ("PSM1",), {"start_ns": 1})
    rec = Recorder(ScriptedSource(script), writer, cal, "t", ("PSM1",), stale_s=0.1)
    for _ in range(len(script) + 2):
        rec.step(0.01)
    rec.close()
    r = read_recording(tmp_path / "bad")
    stamps = r.stamps["/PSM1/task_cp"]
    assert 0 not in stamps and 120 * ms not in stamps and 130 * ms not in stamps
    assert np.all(np.diff(stamps) > 0)  # nothing out of order
    assert np.isfinite(r.poses["/PSM1/task_cp"]).all()
    reasons = " | ".join(g["reason"] for g in r.gaps if g["stream"] == "PSM1")
    assert "stamp 0" in reasons and "stale" in reasons and "backwards" in reasons


@pytest.mark.slow
def test_sigkill_loses_at_most_the_last_second(tmp_path):
    out = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dvstear.cli.main",
            "record",
            "--source",
            "sim",
            "--oracle",
            "--duration",
            "30",
            "--realtime",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    last = None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("recorded up to"):
            last = int(line.split()[3])
            if line.split()[5].startswith("(4"):
                break
    # the recorder printed that everything up to `last` is on disk; kill it without warning
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert last is not None
    rec = read_recording(out)
    assert rec.truncated  # no footer: it was killed
    stamps = rec.stamps["/PSM1/task_cp"]
    # every sample up to what was reported saved is in the file (the writer flushes every 0.5 s of
    # data, and reports only what it flushed, however far a loaded machine makes it lag)
    expected = np.arange(stamps[0], last - 10_000_000, 10_000_000)
    assert np.isin(expected, stamps).all(), "a sample reported as saved is missing"
    assert stamps[-1] >= last - 10_000_000


@pytest.mark.slow
def test_fuzzed_and_truncated_files_fail_cleanly(tmp_path):
    writer = RecordingWriter(tmp_path / "ok", ("PSM1",), {"start_ns": 1})
    for k in range(400):
        writer.write_pose("/PSM1/task_cp", 1_000_000 + k * 10_000_000, _pose(k * 1e-4), "task/t")
    writer.close()
    data = (tmp_path / "ok" / "ok.mcap").read_bytes()
    rng = np.random.default_rng(0)
    outcomes = {"read": 0, "error": 0}
    for i in range(150):
        mutated = bytearray(data)
        if i % 3 == 0:
            mutated = mutated[: rng.integers(0, len(data))]
        else:
            for _ in range(rng.integers(1, 20)):
                mutated[rng.integers(0, len(mutated))] = rng.integers(0, 256)
        f = tmp_path / f"f{i}.mcap"
        f.write_bytes(bytes(mutated))
        try:
            rec = read_recording(f)
            outcomes["read"] += 1
            for st, poses in ((rec.stamps.get("/PSM1/task_cp"), rec.poses.get("/PSM1/task_cp")),):
                if st is not None:
                    assert len(st) == len(poses)
        except RecordingError:
            outcomes["error"] += 1
    assert outcomes["read"] > 0 and outcomes["error"] > 0


def test_refuses_to_overwrite(tmp_path):
    RecordingWriter(tmp_path / "x", ("PSM1",), {"start_ns": 1}).close()
    with pytest.raises(RecordingError, match="exists already"):
        RecordingWriter(tmp_path / "x", ("PSM1",), {"start_ns": 1})
    with pytest.raises(RecordingError, match="not an MCAP file"):
        (tmp_path / "y.mcap").write_bytes(b"hello")
        read_recording(Path(tmp_path / "y.mcap"))


@pytest.mark.slow
def test_pedal_taps_mark_segments(tmp_path):
    from dvstear.sim import DVRKTwin, SimRobotSource

    twin = DVRKTwin(task="wire-chaser", setup="A")
    clock = ManualClock(twin.epoch_ns)
    cal = TaskCalibration(np.eye(4), np.eye(4), np.eye(4), np.eye(4), np.eye(4), {"PSM1": np.eye(4), "PSM3": np.eye(4)})
    with SimRobotSource(twin, clock=clock) as robot:
        writer = RecordingWriter(tmp_path / "seg", twin.psm_names, {"start_ns": 1})
        rec = Recorder(robot, writer, cal, "wire-chaser", twin.psm_names, segment_button="camera")
        while clock.now_ns() < twin.end_ns:
            clock.advance(200_000_000)
            rec.step(0.0)
        rec.close()
    r = read_recording(tmp_path / "seg")
    names = [s["name"] for s in r.segments]
    assert names == ["start", "half_way", "end"]
    half = r.segments[1]["stamp_ns"] - twin.epoch_ns
    assert abs(half * 1e-9 - twin.run.segments["half_way"]) < 0.3


def test_joint_states_of_another_length_are_a_gap_not_a_crash(tmp_path):
    w = RecordingWriter(tmp_path / "j", ("PSM1",), {"start_ns": 1})
    for k in range(5):
        q = np.zeros(6) if k != 2 else np.zeros(0)  # one sample taken before the arm's joints were known
        w.write_joints("/PSM1/measured_js", 1_000 + k * 10_000_000, PSM_NAMES if k != 2 else (), q)
    w.close()
    rec = read_recording(tmp_path / "j")
    assert rec.joints["/PSM1/measured_js"].shape == (4, 6)
    assert len(rec.stamps["/PSM1/measured_js"]) == 4
    gap = [g for g in rec.gaps if g["stream"] == "/PSM1/measured_js"]
    assert gap and "instead of 6" in gap[0]["reason"]


def test_a_psm_sample_before_its_ecm_pose_waits_for_it(tmp_path):
    """Over ROS the topics of one tick arrive in any order: a PSM sample whose ECM pose comes in a
    later read pairs with it (no gap), and one whose ECM pose never comes is a gap with a reason."""
    ms = 1_000_000
    script = []
    for k in range(1, 11):
        ecm, psm = _tick(k * 10 * ms)
        # every other tick the PSM's message is read before the ECM's, in an earlier read
        script += [(k * 10 * ms, [psm]), (k * 10 * ms + ms, [ecm])] if k % 2 else [(k * 10 * ms, [ecm, psm])]
    _, last = _tick(150 * ms)
    script += [(150 * ms, [last])]  # its ECM pose never comes (the last is 50 ms older): the recording ends
    cal = TaskCalibration(np.eye(4), np.eye(4), np.eye(4), np.eye(4), np.eye(4), {"PSM1": np.eye(4)})
    writer = RecordingWriter(tmp_path / "order", ("PSM1",), {"start_ns": 1})
    rec = Recorder(ScriptedSource(script), writer, cal, "t", ("PSM1",), stale_s=0.5)
    for _ in range(len(script) + 2):
        rec.step(0.001)
    rec.close()
    r = read_recording(tmp_path / "order")
    stamps = list(r.stamps["/PSM1/task_cp"])
    assert stamps == [k * 10 * ms for k in range(1, 11)]
    assert any(g["stream"] == "PSM1" and "no ECM pose" in g["reason"] for g in r.gaps), r.gaps


def test_a_topic_read_as_one_block_equals_it_read_message_by_message(tmp_path, monkeypatch):
    """The reader's block path (a topic's messages share one layout) gives exactly what rosbags'
    message-by-message reading gives; a topic whose messages differ in layout (another frame id
    in one message, other joint names) is read message by message, right."""
    import dvstear.recording.reader as reader

    rng = np.random.default_rng(3)
    w = RecordingWriter(tmp_path / "b", ("PSM1",), {"start_ns": 1})
    for k in range(40):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R * np.sign(np.linalg.det(R)), rng.normal(0.0, 0.1, 3)
        stamp = 1_000 + k * 10_000_000
        w.write_pose("/PSM1/measured_cp", stamp, T, "ECM")
        w.write_pose("/PSM1/task_cp", stamp, T, "task/wire-chaser" if k != 17 else "task/other")
        w.write_joints("/PSM1/measured_js", stamp, PSM_NAMES if k != 5 else ("a",) * 6, rng.normal(size=6))
    w.close()
    fast = read_recording(tmp_path / "b")
    calls = []
    monkeypatch.setattr(reader, "_fast_arrays", lambda *a: calls.append(a[2]))
    slow = read_recording(tmp_path / "b")
    assert calls, "the message-by-message path was taken"
    for topic in slow.poses:
        np.testing.assert_array_equal(fast.poses[topic], slow.poses[topic])
        np.testing.assert_array_equal(fast.stamps[topic], slow.stamps[topic])
    for topic in slow.joints:
        np.testing.assert_array_equal(fast.joints[topic], slow.joints[topic])
    assert fast.joint_names == slow.joint_names and fast.gaps == slow.gaps
    assert len(fast.poses["/PSM1/task_cp"]) == 40  # the odd message read too
    # and the block path was the one that read the uniform topic
    assert reader._fast_arrays(reader.typestore(), [], "geometry_msgs/msg/PoseStamped") is None
