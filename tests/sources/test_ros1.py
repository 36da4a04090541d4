"""ROS 1 backend against a real roscore: the twin as a ROS node, recording, playback, staleness, contract."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from tests.sources.conftest import start_twin

RES = "640x360"

# These tests run real ROS nodes in real time on a 2-core machine shared with the other test worker:
# a stall of the CPU (not of the code) can cost a frame or a deadline, so each may run up to 3 times.
realtime = pytest.mark.flaky(reruns=2, reruns_delay=2)


def _twin(epoch_ns=None):
    from dvstear.sim import DVRKTwin
    from dvstear.sim.endoscope import EndoscopeConfig

    twin = DVRKTwin(task="wire-chaser", setup="A", seed=0, endoscope=EndoscopeConfig(width=640, height=360))
    if epoch_ns is not None:
        twin.epoch_ns = epoch_ns
    return twin


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    from dvstear.sim.oracle import write_truth_rig

    return write_truth_rig(_twin(), tmp_path_factory.mktemp("rig") / "rig").path


def _stop(proc):
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=15)
    except Exception:
        proc.kill()


@realtime
def test_contract_topics_types_and_frames(roscore):
    """Every topic the backends and the twin node use, with its type and frame_id, against the one table."""
    import rosgraph

    from dvstear.sources.contract import contract, markdown_table
    from dvstear.sources.ros1 import Ros1RobotSource, Ros1VideoSource

    node = start_twin(roscore, "--duration", "6", "--resolution", "320x180", "--fps", "4")
    try:
        robot, video = Ros1RobotSource(), Ros1VideoSource()
        with robot, video:
            deadline = time.monotonic() + 25
            frames_ok = False
            while time.monotonic() < deadline:
                robot.read(0.1)
                if video.read(0.0) is not None:
                    frames_ok = True
                if frames_ok and robot.latest("PSM3") is not None:
                    break
            assert frames_ok and robot.latest("PSM3") is not None
            table = {t.name: t for t in contract()}
            published = dict(rosgraph.Master("/test").getPublishedTopics(""))
            for name, t in table.items():
                if t.role == "output":
                    continue
                assert published.get(name) == t.ros1_type, (name, published.get(name))
            subscribed = {s.name: s.type for s in robot._subs + video._subs}
            for name, typ in subscribed.items():
                assert name in table and table[name].ros1_type == typ
            assert {n for n, t in table.items() if t.role in ("robot", "button", "video", "camera_info")} == set(
                subscribed
            )
            # frame_ids as the console sets them: PSM poses in ECM, the ECM pose in Cart
            import rospy
            from geometry_msgs.msg import PoseStamped

            for name in ("/PSM1/measured_cp", "/ECM/measured_cp"):
                msg = rospy.wait_for_message(name, PoseStamped, timeout=5)
                assert msg.header.frame_id == table[name].frame_id
                assert msg.header.stamp.to_nsec() > 0
    finally:
        _stop(node)
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    assert markdown_table() in readme, "the README's topic table is not contract.markdown_table()"


@realtime
def test_record_over_ros_matches_in_process(roscore, rig, tmp_path, capsys):
    """`dvstear record --source ros1` of the twin node == an in-process recording of the same twin."""
    from dvstear.cli.main import main
    from dvstear.recording.reader import read_recording

    epoch = time.time_ns() + 4_000_000_000
    node = start_twin(roscore, "--duration", "40", "--resolution", RES, "--fps", "5", "--epoch-ns", str(epoch))
    try:
        out = tmp_path / "ros.mcap"
        args = ["record", "--source", "ros1", "--rig", str(rig), "--duration", "3", "--out", str(out)]
        assert main(args) == 0
    finally:
        _stop(node)
    rec = read_recording(tmp_path / "ros")
    twin = _twin(epoch)
    for arm in ("ECM", "PSM1", "PSM3"):
        st = rec.stamps[f"/{arm}/measured_cp"]
        assert len(st) >= 295, (arm, len(st))
        assert np.all(np.diff(st) == 10_000_000), f"{arm}: samples dropped at 100 Hz"
        # the raw samples are the twin's, exactly (same epoch, same sample index -> same noise)
        for i in (0, len(st) // 2, len(st) - 1):
            k = (int(st[i]) - epoch) // 10_000_000
            ref = twin.reported_arm(arm, int(st[i]), k).measured_cp
            np.testing.assert_allclose(rec.poses[f"/{arm}/measured_cp"][i], ref, atol=1e-9)
    assert not [g for g in rec.gaps if g["stream"] in ("ECM", "PSM1", "PSM3")]
    assert rec.timing["/PSM1/measured_cp"]["missed"] == 0
    # task-frame poses against the in-process pipeline: differ only by the registration's frames
    truth = twin.evaluation()
    for psm in ("PSM1", "PSM3"):
        st, poses = rec.s_T_psm(psm)
        err = [
            np.linalg.norm(p[:3, 3] - truth.s_T_psm(psm, int(t))[:3, 3])
            for t, p in zip(st[::50], poses[::50], strict=True)
        ]
        assert max(err) < 1.0e-3, err


@realtime
def test_killed_publisher_is_a_gap_and_recording_resumes(roscore, tmp_path):
    from dvstear.chain import TaskCalibration
    from dvstear.recording.reader import read_recording
    from dvstear.recording.recorder import Recorder, recording_metadata
    from dvstear.recording.writer import RecordingWriter
    from dvstear.sources.ros1 import Ros1RobotSource

    twin = _twin()
    truth = twin.evaluation()
    t0 = twin.epoch_ns
    cal = TaskCalibration(truth.lc_T_s(t0), truth.rc_T_s(t0), truth.ecm_T_lc, truth.ecm_T_rc, truth.cart_T_ecm(t0), {})
    node = start_twin(roscore, "--no-video", "--duration", "30")
    robot = Ros1RobotSource()
    with robot:
        deadline = time.monotonic() + 20
        while robot.latest("PSM1") is None and time.monotonic() < deadline:
            robot.read(0.1)
        writer = RecordingWriter(
            tmp_path / "kill", ("PSM1", "PSM3"), recording_metadata(cal, twin.task.raw, {}, "A", 0)
        )
        recorder = Recorder(robot, writer, cal, "wire-chaser", stale_s=0.1)
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            recorder.step(0.02)
        killed_at = time.time_ns()
        node.kill()
        node.wait()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            recorder.step(0.02)
        node = start_twin(roscore, "--no-video", "--duration", "30")
        resumed = False
        deadline = time.monotonic() + 25
        while time.monotonic() < deadline:
            before = recorder.stats.samples["PSM1"]
            recorder.step(0.02)
            if recorder.stats.samples["PSM1"] > before and time.time_ns() > killed_at + 2e9:
                resumed = True
                break
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            recorder.step(0.02)
        recorder.close()
    _stop(node)
    assert resumed
    rec = read_recording(tmp_path / "kill")
    gaps = [g for g in rec.gaps if g["stream"] == "PSM1" and g["start_ns"] <= killed_at + 20_000_000 < g["end_ns"]]
    assert len(gaps) == 1, rec.gaps  # (a loaded CPU may add short stale gaps elsewhere: they are right too)
    g = gaps[0]
    assert "stale" in g["reason"]
    assert g["detected_ns"] - g["start_ns"] <= 200_000_000, (g["detected_ns"] - g["start_ns"]) / 1e6
    assert g["start_ns"] <= killed_at + 20_000_000 < g["end_ns"]
    st = rec.stamps["/PSM1/measured_cp"]
    assert (st > g["end_ns"] - 1).any() and (st < g["start_ns"] + 1).any()  # samples on both sides


@realtime
def test_play_publishes_ar_images_at_the_video_rate(roscore, rig, tmp_path, capsys):
    import rospy
    from sensor_msgs.msg import Image

    from dvstear.cli.main import main
    from dvstear.sources.ros1 import init_node
    from tests.recording.test_record_twin import record

    _twin_obj, _rec = record(tmp_path, seconds=6.0, start_s=2.0)
    init_node()
    got, raw = [], []
    sub = rospy.Subscriber(
        "/jhu_daVinci/left/image_ar", Image, lambda m: got.append((time.time_ns(), m.header.stamp.to_nsec()))
    )
    sub_raw = rospy.Subscriber("/jhu_daVinci/left/image_raw", Image, lambda m: raw.append(m.header.stamp.to_nsec()))
    node = start_twin(roscore, "--duration", "90", "--resolution", RES, "--fps", "5")
    try:
        args = ["play", str(tmp_path / "rec"), "--source", "ros1", "--rig", str(rig), "--fps", "5", "--duration", "4"]
        assert main([*args, "--msaa", "0", "--json"]) == 0
    finally:
        _stop(node)
        sub.unregister()
        sub_raw.unregister()
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    n = doc["playback"]["composited"]
    assert n >= 15 and len(got) >= n - 1  # every composited frame reached the subscriber
    stamps = np.array([s for _, s in got])
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
    # at the video rate: the raw frames' rate over the same stretch (the twin renders up to 5 fps)
    inside = np.array([s for s in raw if stamps[0] <= s <= stamps[-1]])
    raw_rate = (len(inside) - 1) / ((inside[-1] - inside[0]) * 1e-9)
    assert abs(rate - raw_rate) < 0.15 * raw_rate, (rate, raw_rate)
    added = doc["playback"]["added_latency_ms_median"]
    assert 0 < added < 1000
    print(f"AR images: {len(got)} at {rate:.1f} Hz (video {raw_rate:.1f} Hz), added latency {added:.1f} ms median")
