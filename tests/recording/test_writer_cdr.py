"""The writer's own CDR of poses and joint states is byte for byte what rosbags serialises."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dvstear.geometry.transforms import pq_xyzw_from_transform
from dvstear.recording.topics import JOINTS, POSE
from dvstear.recording.writer import RecordingWriter


@pytest.fixture
def writer(tmp_path):
    w = RecordingWriter(tmp_path / "bag", ("PSM1",), {"start_ns": 1})
    yield w
    w.close()


def _header(T, stamp_ns, frame_id):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
        frame_id=frame_id,
    )


@pytest.mark.parametrize("frame_id", ["", "E", "EC", "ECM", "ECM1", "task", "PSM1_base", "überframe"])
def test_a_pose_is_what_rosbags_serialises(writer, frame_id):
    T = writer.ts.types
    rng = np.random.default_rng(len(frame_id))
    for k in range(20):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.random(random_state=k).as_matrix()
        pose[:3, 3] = rng.normal(size=3)
        stamp = int(rng.integers(0, 2_000_000_000 * 10**9))
        t, q = pq_xyzw_from_transform(pose)
        msg = T[POSE](
            header=_header(T, stamp, frame_id),
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=t[0], y=t[1], z=t[2]),
                orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )
        assert writer._pose_cdr(stamp, pose, frame_id) == bytes(writer.ts.serialize_cdr(msg, POSE))


@pytest.mark.parametrize(
    "names",
    [(), ("a",), ("outer_yaw", "outer_pitch", "outer_insertion", "outer_roll", "outer_wrist_pitch", "outer_wrist_yaw"),
     ("jaw",), ("ab", "abc", "abcd", "abcde"), ("SUJ_PSM1_J0", "SUJ_PSM1_J1", "SUJ_PSM1_J2")],
)  # fmt: skip
def test_joint_states_are_what_rosbags_serialises(writer, names):
    T = writer.ts.types
    rng = np.random.default_rng(len(names))
    for n in sorted({0, 1, len(names), 6}):
        pos = rng.normal(size=n)
        stamp = int(rng.integers(0, 2_000_000_000 * 10**9))
        msg = T[JOINTS](
            header=_header(T, stamp, ""), name=list(names), position=pos, velocity=np.zeros(0), effort=np.zeros(0)
        )
        assert writer._joints_cdr(stamp, names, pos) == bytes(writer.ts.serialize_cdr(msg, JOINTS)), (names, n)
