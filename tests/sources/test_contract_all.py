"""One contract over every source: the twin, ROS 1, ROS 2 and a recording give the same messages.

The same message kinds (:class:`ArmState`, :class:`ButtonEvent`, :class:`StereoFrame`), arm and
joint names, pose frames (``measured_cp`` of a PSM is ``ecm_T_psm``, of the ECM ``cart_T_ecm``: the
twin's reported values, exactly), and stamp semantics (integer ns on one clock, 100 Hz ticks shared
by the arms, stamp 0 = no data and no pose) from each, checked by one function.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from dvstear.sources.base import BUTTONS, ArmState, ButtonEvent, StereoFrame

PSM_JOINTS = ("yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw")
ECM_JOINTS = ("yaw", "pitch", "insertion", "roll")
RES = (320, 180)
SAMPLES = 120  # per arm


def _twin(epoch_ns: int):
    from dvstear.sim import DVRKTwin
    from dvstear.sim.endoscope import EndoscopeConfig

    twin = DVRKTwin(task="wire-chaser", setup="A", seed=0, endoscope=EndoscopeConfig(width=RES[0], height=RES[1]))
    twin.epoch_ns = epoch_ns
    return twin


def _collect(src, after_ns: int = 0, timeout_s: float = 60.0, invalid_probe=None):
    """Messages (arm samples at or after ``after_ns``, every button event) and one stereo frame."""
    msgs: list = []
    frame = None
    deadline = time.monotonic() + timeout_s
    counts = dict.fromkeys(("ECM", "PSM1", "PSM3"), 0)
    while min(counts.values()) < SAMPLES or frame is None:
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out collecting from {src.kind}: {counts}, frame {frame is not None}")
        for m in src.robot.read(0.05):
            if isinstance(m, ArmState) and m.stamp_ns and m.stamp_ns < after_ns:
                continue
            msgs.append(m)
            if isinstance(m, ArmState) and m.arm in counts and m.valid:
                counts[m.arm] += 1
        if frame is None and src.video is not None:
            f = src.video.read(0.0)
            if f is not None and f.stamp_ns >= after_ns:
                frame = f
    probe = invalid_probe(src) if invalid_probe else None
    return {"arms": src.robot.arms, "messages": msgs, "frame": frame, "probe": probe, "timing": src.timing()}


def _check(doc, epoch_ns: int, live: bool) -> None:
    twin = _twin(epoch_ns)
    assert set(doc["arms"]) == {"ECM", "PSM1", "PSM3"}
    by_arm: dict[str, list[ArmState]] = {"ECM": [], "PSM1": [], "PSM3": []}
    for m in doc["messages"]:
        assert isinstance(m, ArmState | ButtonEvent), type(m)
        assert isinstance(m.stamp_ns, int)
        if isinstance(m, ButtonEvent):
            assert m.button in BUTTONS and m.state in (0, 1, 2), m
            continue
        assert m.arm in by_arm, m.arm
        assert m.valid and m.stamp_ns > 0, "only a live robot source gives invalid samples here"
        by_arm[m.arm].append(m)
    ticks = {}
    for arm, states in by_arm.items():
        stamps = np.array([s.stamp_ns for s in states], dtype=np.int64)
        assert len(stamps) >= SAMPLES
        steps = np.diff(stamps)
        assert (steps > 0).all() and (steps % 10_000_000 == 0).all(), f"{arm}: not on the 100 Hz ticks, in order"
        if not live:
            assert (steps == 10_000_000).all(), f"{arm}: a sample missing"
        ticks[arm] = set(stamps.tolist())
        for s in states[:: max(1, len(states) // 5)]:
            assert s.joint_names == (ECM_JOINTS if arm == "ECM" else PSM_JOINTS)
            assert s.joint_positions.shape == (len(s.joint_names),)
            assert (s.jaw is None) == (arm == "ECM")
            k = (s.stamp_ns - epoch_ns) // 10_000_000
            ref = twin.reported_arm(arm, s.stamp_ns, k)
            # the same frames: ecm_T_psm for a PSM, cart_T_ecm for the ECM, as the twin reports them
            np.testing.assert_allclose(s.measured_cp, ref.measured_cp, atol=1e-9)
            np.testing.assert_allclose(s.joint_positions, ref.joint_positions, atol=1e-9)
            if arm != "ECM":
                assert s.jaw == pytest.approx(ref.jaw, abs=1e-9)
    common = ticks["ECM"] & ticks["PSM1"] & ticks["PSM3"]
    assert len(common) >= 0.9 * min(len(t) for t in ticks.values()), "the arms are not sampled on the same ticks"
    f = doc["frame"]
    assert isinstance(f, StereoFrame)
    assert f.left.shape == f.right.shape == (RES[1], RES[0], 3) and f.left.dtype == np.uint8
    assert f.left_camera.size == f.right_camera.size == RES
    assert isinstance(f.stamp_ns, int) and f.stamp_ns >= epoch_ns
    for stream, t in doc["timing"].items():
        assert {"messages", "missed", "latency_ms_median", "latency_ms_p99"} <= set(t), stream


# --- the twin -----------------------------------------------------------------------------------


def test_contract_sim():
    from dvstear.backends import SourceConfig, open_sources

    with open_sources("sim", SourceConfig(resolution=RES)) as src:
        epoch = src.twin.epoch_ns
        doc = _collect(src)
    _check(doc, epoch, live=False)


# --- a recording (made on the twin, with its video) ---------------------------------------------


@pytest.mark.slow
def test_contract_recording(tmp_path):
    from dvstear.backends import SourceConfig, open_sources
    from dvstear.cli.main import main

    out = tmp_path / "rec.mcap"
    assert (
        main(
            [
                "record",
                "--source",
                "sim",
                "--oracle",
                "--duration",
                "2",
                "--resolution",
                "320x180",
                "--video",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    with open_sources("recording", SourceConfig(recording=tmp_path / "rec")) as src:
        assert src.video is not None and src.task is not None and src.task.name == "wire-chaser"
        doc = _collect(src)
        assert src.robot.finished or len(doc["messages"]) > 0
    _check(doc, _twin(1_000_000_000).epoch_ns, live=False)


@pytest.mark.slow
def test_recording_without_video_has_no_video_source(tmp_path):
    from dvstear.backends import SourceConfig, open_sources
    from dvstear.cli.main import main
    from dvstear.recording.source import RecordingVideoSource
    from dvstear.sources.base import SourceError

    out = tmp_path / "novideo.mcap"
    assert (
        main(["record", "--source", "sim", "--oracle", "--duration", "1", "--resolution", "320x180", "--out", str(out)])
        == 0
    )
    src = open_sources("recording", SourceConfig(recording=tmp_path / "novideo"))
    assert src.video is None
    with pytest.raises(SourceError, match="no video"):
        src.require_video()
    with pytest.raises(SourceError, match="no stereo video"):
        RecordingVideoSource(tmp_path / "novideo")


@pytest.mark.slow
def test_recording_replays_in_real_time_when_asked(tmp_path):
    """``replay_speed=2``: a second of recording takes about half a second (checked loosely: never faster)."""
    from dvstear.backends import SourceConfig, open_sources
    from dvstear.cli.main import main

    out = tmp_path / "rt.mcap"
    assert (
        main(["record", "--source", "sim", "--oracle", "--duration", "1", "--resolution", "320x180", "--out", str(out)])
        == 0
    )
    with open_sources("recording", SourceConfig(recording=tmp_path / "rt", replay_speed=2.0, video=False)) as src:
        t0 = time.monotonic()
        n = 0
        while not src.robot.finished:
            n += len(src.robot.read(0.1))
        elapsed = time.monotonic() - t0
    span_s = (src.robot.end_ns - src.robot.start_ns) * 1e-9
    assert n > 0
    assert elapsed >= 0.9 * span_s / 2.0, (elapsed, span_s)  # paced, not as fast as possible


# --- ROS 1 and ROS 2 (the twin as a node; the reading in its own process) ------------------------


def _ros_contract(kind, epoch_ns):
    from dvstear.backends import SourceConfig, open_sources
    from dvstear.sources.contract import contract
    from tests.sources.test_ros import _start_twin, _stop, graph_contract

    def probe(src):
        """A stamp-0 sample (the dVRK's "no data") arrives as an invalid state without a pose."""
        client = src.client
        t = {x.name: x for x in contract()}["/PSM1/measured_cp"]
        pub = client.advertise(t, depth=10)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            m = client.message_class(t)()
            client.set_stamp(m.header, 0)
            m.header.frame_id = "ECM"
            m.pose.orientation.w = 1.0
            client.publish(pub, m)
            for s in src.robot.read(0.1):
                if isinstance(s, ArmState) and s.arm == "PSM1" and s.stamp_ns == 0:
                    client.unadvertise(pub)
                    return {"valid": s.valid, "pose": s.measured_cp}
        client.unadvertise(pub)
        return None

    res = f"{RES[0]}x{RES[1]}"
    node = _start_twin(
        kind, "--duration", "60", "--resolution", res, "--fps", "5", "--epoch-ns", str(epoch_ns), errors="realistic"
    )
    try:
        with open_sources(kind, SourceConfig(task="wire-chaser")) as src:
            doc = _collect(src, after_ns=epoch_ns, timeout_s=90, invalid_probe=probe)
            # the same node's graph: every topic's type and QoS, the frame_ids (one node for both)
            doc["graph"] = graph_contract(src, kind)
            return doc
    finally:
        _stop(node)


@pytest.mark.slow
@pytest.mark.xdist_group("ros-realtime")
def test_contract_ros(ros):
    """The contract over ROS 1 and ROS 2, and every topic the sources and the twin node use, with its
    type, frame_id and QoS, against the one table (``dvstear.sources.contract``, the README's)."""
    from dvstear.sources.contract import contract, markdown_table

    epoch = time.time_ns() + 6_000_000_000
    doc = ros.run(_ros_contract, ros.kind, epoch)
    probe = doc["probe"]
    assert probe is not None, "a stamp-0 message never arrived"
    assert probe["valid"] is False and probe["pose"] is None
    _check(doc, epoch, live=True)
    table = {t.name: t for t in contract()}
    for name, frame_id in doc["graph"]["frame_ids"].items():
        assert frame_id == table[name].frame_id
        assert doc["graph"]["stamps"][name] > 0
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    assert markdown_table() in readme, "the README's topic table is not contract.markdown_table()"
