"""The ROS backends against real ROS, each test once over ROS 1 (a roscore) and once over ROS 2 (its own domain).

The twin runs as a separate node (``dvstear sim --ros1|--ros2``); dvstear's commands and sources talk
to it exactly as to a dVRK console. Each test's ROS part runs in a fresh process (``ros.run``): one
process speaks one ROS version, as in a lab. Nothing here asserts a count reached within a time window or a
rate: what was received is compared with what was sent, and waits are on events with generous
timeouts, so the tests hold on a busy machine.
"""

from __future__ import annotations

import json
import signal
import threading
import time

import numpy as np
import pytest

RES = "640x360"

# Real-time ROS nodes on two cores: one such test at a time (the twin's niced video process starves
# when two of them run beside each other and the other worker's work), and none beside the tests
# that run Dask workers of their own (tests/parallel/test_cluster.py, the simulated study).
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("ros-realtime")]


def _twin(epoch_ns=None):
    from dvstear.sim import DVRKTwin, ErrorModel
    from dvstear.sim.endoscope import EndoscopeConfig

    # the rigid error profile: these tests check the transport against the twin, with the truth rig
    # (whose rigid correction removes the rigid profile's errors exactly)
    twin = DVRKTwin(
        task="wire-chaser",
        setup="A",
        seed=0,
        endoscope=EndoscopeConfig(width=640, height=360),
        error_model=ErrorModel.profile("rigid"),
    )
    if epoch_ns is not None:
        twin.epoch_ns = epoch_ns
    return twin


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    from dvstear.sim.oracle import write_truth_rig

    return write_truth_rig(_twin(), tmp_path_factory.mktemp("rig") / "rig").path


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=15)
    except Exception:
        proc.kill()
        proc.wait()


def _wait(predicate, timeout_s: float, what: str, poll=None) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            # (a plain exception: this runs in a child process, whose exceptions are pickled back)
            raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")
        if poll is not None:
            poll()
        else:
            time.sleep(0.05)


def _wait_for_video(kind, timeout_s: float = 120.0) -> None:
    """Until the twin node's first stereo frame is out (its start takes long on a busy machine)."""
    with _sources(kind) as src:
        _wait(lambda: src.video.read(0.2) is not None, timeout_s, "the twin node's first stereo frame")


def _sources(kind, **kw):
    from dvstear.backends import SourceConfig, open_sources

    return open_sources(kind, SourceConfig(task="wire-chaser", **kw))


def _start_twin(kind, *args, errors="rigid"):
    from tests.sources.conftest import RosEnv

    return RosEnv(kind, dict(__import__("os").environ)).start_twin(*args, "--errors", errors)


def graph_contract(src, kind) -> dict:
    """Every topic the sources (``src``, open on a twin node) and the twin node use, with its type
    and QoS, against the one table; the frame_ids and stamps of raw pose messages as the console
    sets them (PSM poses in ECM, the ECM pose in Cart). Run in the ROS child of ``test_contract_ros``
    (``tests/sources/test_contract_all.py``), on the node whose messages it checks."""
    from dvstear.sources.contract import QOS_LATCHED, QOS_SENSOR, contract, stamp_ns

    table = {t.name: t for t in contract()}
    subscribed = {**src.robot.subscribed, **src.video.subscribed}
    wanted = {n for n, t in table.items() if t.role in ("robot", "button", "video", "camera_info")}
    assert set(subscribed) == wanted, set(subscribed) ^ wanted
    for name, t in subscribed.items():
        assert table[name] == t
    client = src.client
    info: dict = {}
    _wait(
        lambda: info.update(client.topic_info()) or all(info.get(n) for n in subscribed),
        30,
        "every contract topic on the graph",
    )
    for name in subscribed:
        t = table[name]
        pubs = [p for p in info[name] if p.get("node", "dvstear_twin") != "dvstear"]  # not our own
        types = {p["type"] for p in pubs}
        assert types == {t.ros1_type if kind == "ros1" else t.ros2_type}, (name, types)
        if kind == "ros2":
            for p in pubs:
                assert p["reliability"] == ("best_effort" if t.qos == QOS_SENSOR else "reliable"), (name, p)
                assert p["durability"] == ("transient_local" if t.qos == QOS_LATCHED else "volatile"), (name, p)
    got: dict = {}
    handles = [
        client.subscribe(table[n], lambda m, n=n: got.setdefault(n, m), depth=10)
        for n in ("/PSM1/measured_cp", "/ECM/measured_cp")
    ]
    _wait(lambda: len(got) == 2, 20, "raw pose messages")
    for h in handles:
        client.unsubscribe(h)
    return {
        "frame_ids": {name: msg.header.frame_id for name, msg in got.items()},
        "stamps": {name: stamp_ns(msg.header) for name, msg in got.items()},
    }


def _record_and_play(kind, rig, out, epoch):
    """One twin node (640x360, 10 fps) for both: ``dvstear record`` of it for 3 s, then ``dvstear
    play`` of that recording over it while a separate subscriber counts the AR images."""
    from dvstear.cli.main import main

    # 10 fps: the registration's frames come in 2 s (the recording's rate is the kinematics')
    node = _start_twin(kind, "--duration", "120", "--resolution", RES, "--fps", "10", "--epoch-ns", str(epoch))
    try:
        _wait_for_video(kind)
        rc = main(["record", "--source", kind, "--rig", str(rig), "--duration", "3", "--out", str(out)])
        return rc, (_play(kind, rig, out.with_suffix("")) if rc == 0 else None)
    finally:
        _stop(node)


_RUNS: dict = {}


def _record_and_play_once(ros, rig, tmp_path_factory):
    """:func:`_record_and_play` once per ROS version, for the record test and the play test."""
    if ros.kind not in _RUNS:
        # the twin's clock starts when its node is about up (any epoch gives the same samples: a node
        # up later publishes from its clock's present tick, on the same 100 Hz grid)
        epoch = time.time_ns() + 3_000_000_000
        out = tmp_path_factory.mktemp(f"record-play-{ros.kind}") / "ros.mcap"
        _RUNS[ros.kind] = (epoch, out.with_suffix(""), *ros.run(_record_and_play, ros.kind, rig, out, epoch))
    return _RUNS[ros.kind]


def test_record_over_ros_matches_in_process(ros, rig, tmp_path_factory):
    """`dvstear record --source ros1|ros2` of the twin node: the twin's own samples at 100 Hz, and
    every one it published between the first and the last recorded is in the recording or accounted
    for (inside a reported gap, or counted missed in the recording's stream timing). How many a
    starved machine misses is a benchmark's question (benchmarks/bench_ros.py), not this test's."""
    from dvstear.recording.reader import read_recording

    epoch, recording, rc, _played = _record_and_play_once(ros, rig, tmp_path_factory)
    assert rc == 0
    rec = read_recording(recording)
    assert rec.metadata["source"] == ros.kind
    twin = _twin(epoch)
    for arm in ("ECM", "PSM1", "PSM3"):
        topic = f"/{arm}/measured_cp"
        st = rec.stamps[topic]
        assert len(st) >= 3, (arm, len(st))
        assert np.all((st - epoch) % 10_000_000 == 0), f"{arm}: stamps off the twin's 100 Hz grid"
        assert np.all(np.diff(st) > 0), f"{arm}: a sample twice or out of order"
        grid = np.arange(st[0], st[-1] + 1, 10_000_000)
        lost = np.setdiff1d(grid, st)
        in_gap = np.zeros(lost.size, dtype=bool)
        for g in rec.gaps:
            if g["stream"] in (arm, topic):
                in_gap |= (lost > g["start_ns"]) & (lost < g["end_ns"])
        counted = rec.timing.get(topic, {}).get("missed", 0)
        assert (~in_gap).sum() <= counted, f"{arm}: {int((~in_gap).sum())} samples lost without a word"
        # the raw samples are the twin's, exactly (same epoch, same sample index -> same noise)
        for i in (0, len(st) // 2, len(st) - 1):
            k = (int(st[i]) - epoch) // 10_000_000
            ref = twin.reported_arm(arm, int(st[i]), k).measured_cp
            np.testing.assert_allclose(rec.poses[f"/{arm}/measured_cp"][i], ref, atol=1e-9)
    # task-frame poses against the twin's truth: they differ only by the registration's error (from
    # the images; the truth rig's correction removes the rigid profile's errors): 0.01-0.09 mm here.
    # (2.2 mm while the node's video process drew its twin with the default realistic errors.)
    truth = twin.evaluation()
    for psm in ("PSM1", "PSM3"):
        st, poses = rec.s_T_psm(psm)
        err = [
            np.linalg.norm(p[:3, 3] - truth.s_T_psm(psm, int(t))[:3, 3])
            for t, p in zip(st[::50], poses[::50], strict=True)
        ]
        assert max(err) < 0.5e-3, [round(e * 1e3, 3) for e in err]


def _kill_and_resume(kind, out):
    from dvstear.chain import TaskCalibration
    from dvstear.recording.recorder import Recorder, recording_metadata
    from dvstear.recording.writer import RecordingWriter

    twin = _twin()
    truth = twin.evaluation()
    t0 = twin.epoch_ns
    cal = TaskCalibration(truth.lc_T_s(t0), truth.rc_T_s(t0), truth.ecm_T_lc, truth.ecm_T_rc, truth.cart_T_ecm(t0), {})
    node = _start_twin(kind, "--no-video", "--duration", "60")
    try:
        with _sources(kind, video=False) as src:
            robot = src.robot
            _wait(lambda: robot.latest("PSM1") is not None, 60, "the twin node's PSM1", poll=lambda: robot.read(0.1))
            meta = recording_metadata(cal, twin.task.raw, {}, "A", 0)
            recorder = Recorder(robot, RecordingWriter(out, ("PSM1", "PSM3"), meta), cal, "wire-chaser", stale_s=0.1)
            _wait(
                lambda: recorder.stats.samples["PSM1"] > 100,
                30,
                "samples before the kill",
                poll=lambda: recorder.step(0.02),
            )
            killed_at = time.time_ns()
            node.kill()
            node.wait()
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                recorder.step(0.02)
            at_restart = recorder.stats.samples["PSM1"]
            node = _start_twin(kind, "--no-video", "--duration", "60")
            _wait(
                lambda: recorder.stats.samples["PSM1"] > at_restart + 50,
                60,
                "recording to resume after the restart",
                poll=lambda: recorder.step(0.02),
            )
            recorder.close()
    finally:
        _stop(node)
    return killed_at


def test_killed_publisher_is_a_gap_and_recording_resumes(ros, tmp_path):
    from dvstear.recording.reader import read_recording

    killed_at = ros.run(_kill_and_resume, ros.kind, tmp_path / "kill")
    rec = read_recording(tmp_path / "kill")
    gaps = [g for g in rec.gaps if g["stream"] == "PSM1" and g["start_ns"] <= killed_at + 20_000_000 < g["end_ns"]]
    assert len(gaps) == 1, rec.gaps  # (a loaded CPU may add short stale gaps elsewhere: they are right too)
    g = gaps[0]
    assert "stale" in g["reason"]
    # detected after the last sample, and when is recorded (how soon is the machine's: bench_ros.py)
    assert g["detected_ns"] > g["start_ns"], g
    st = rec.stamps["/PSM1/measured_cp"]
    # the gap runs from the last sample before the kill to the first after the restart, none inside
    assert g["start_ns"] in st and g["end_ns"] in st, g
    assert not ((st > g["start_ns"]) & (st < g["end_ns"])).any(), g


def _play(kind, rig, recording):
    """``dvstear play`` of ``recording`` over the twin node that is up (:func:`_record_and_play`)."""
    import io
    from contextlib import redirect_stdout

    from dvstear.backends import ros_client
    from dvstear.cli.main import main
    from dvstear.sources.contract import contract, stamp_ns

    client = ros_client(kind, node_name="dvstear_test")
    table = {t.name: t for t in contract()}
    lock = threading.Lock()
    ar = []

    def on_ar(m):
        with lock:
            ar.append((stamp_ns(m.header), int(m.width), int(m.height), m.encoding))

    sub = client.subscribe(table["/jhu_daVinci/left/image_ar"], on_ar, depth=50)
    try:
        args = ["play", str(recording), "--source", kind, "--rig", str(rig), "--fps", "5", "--duration", "3"]
        out = io.StringIO()
        with redirect_stdout(out):
            rc = main([*args, "--msaa", "0", "--json"])
        doc = json.loads(out.getvalue().strip().splitlines()[-1])
        n = doc["playback"]["frames"]
        _wait(lambda: len(ar) >= n, 120, f"{n} AR images at the subscriber (got {len(ar)})")
        time.sleep(0.5)  # anything more would be a duplicate
    finally:
        client.unsubscribe(sub)
    return rc, doc, list(ar)


def test_play_publishes_ar_images_a_subscriber_receives(ros, rig, tmp_path_factory):
    """`dvstear play --source ros1|ros2` (of the recording the record test made over the same node):
    every frame reaches a separate subscriber, stamped as its video."""
    _epoch, _recording, rc_record, played = _record_and_play_once(ros, rig, tmp_path_factory)
    assert rc_record == 0 and played is not None
    rc, doc, ar = played
    assert rc == 0
    # every frame played goes out, with ghosts once the ECM pose is known (a live camera: frames
    # the player could not keep up with are dropped for the newest, so how many is the machine's)
    n = doc["playback"]["frames"]
    assert n >= 1 and doc["playback"]["composited"] >= 1, doc["playback"]
    assert len(ar) == n  # each frame exactly once
    assert {(w, h, e) for _, w, h, e in ar} == {(640, 360, "rgb8")}
    stamps = [s for s, *_ in ar]
    assert len(set(stamps)) == n and stamps == sorted(stamps), "AR images stamped as their video frames, in order"
    assert doc["playback"]["added_latency_ms_median"] > 0  # measured; its size is bench_ros.py's
