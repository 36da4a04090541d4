"""The contract table and conversions (no ROS needed), and ROS 2's clear refusal where rclpy is absent."""

from __future__ import annotations

from types import SimpleNamespace as Ns

import numpy as np
import pytest

from dvstear.sources.contract import contract, image_to_rgb, markdown_table, pose_from_msg, stamp_ns


def test_table_has_the_consoles_topics_types_and_frames():
    t = {x.name: x for x in contract(("PSM1", "PSM3"), "ECM", "rig")}
    assert t["/PSM1/measured_cp"].ros1_type == "geometry_msgs/PoseStamped" and t["/PSM1/measured_cp"].frame_id == "ECM"
    assert t["/ECM/measured_cp"].frame_id == "Cart"
    assert t["/PSM3/jaw/measured_js"].ros2_type == "sensor_msgs/msg/JointState"
    assert t["/console/camera"].qos.endswith("transient_local")
    assert {"/rig/left/image_raw", "/rig/right/camera_info", "/rig/left/image_ar"} <= set(t)
    assert "/rig/left/image_raw/compressed" in {x.name for x in contract(rig="rig", compressed=True)}
    assert markdown_table().count("\n") == len(contract()) + 1


def test_conversions_of_either_ros_version():
    h1 = Ns(stamp=Ns(secs=3, nsecs=5))
    h2 = Ns(stamp=Ns(sec=3, nanosec=5))
    assert stamp_ns(h1) == stamp_ns(h2) == 3_000_000_005
    pose = Ns(pose=Ns(position=Ns(x=0.1, y=0.2, z=0.3), orientation=Ns(x=0.0, y=0.0, z=0.0, w=1.0)))
    np.testing.assert_allclose(pose_from_msg(pose)[:3, 3], [0.1, 0.2, 0.3])
    pose.pose.orientation.w = float("nan")
    assert pose_from_msg(pose) is None
    bgr = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    img = Ns(encoding="bgr8", height=2, width=3, step=9, data=bgr.tobytes())
    np.testing.assert_array_equal(image_to_rgb(img), bgr[..., ::-1])
    # an rgb8 image comes back writable: the ghosts and cues are drawn on it (OpenCV 5 refuses a
    # read-only array), and drawing on it leaves the message alone
    raw = bgr.tobytes()
    rgb = image_to_rgb(Ns(encoding="rgb8", height=2, width=3, step=9, data=raw))
    assert rgb.flags.writeable
    import cv2

    cv2.rectangle(rgb, (0, 0), (1, 1), (255, 255, 255), -1)
    assert raw == bgr.tobytes()
    from dvstear.sources.base import SourceError

    with pytest.raises(SourceError, match="truncated"):
        image_to_rgb(Ns(encoding="rgb8", height=2, width=3, step=9, data=b"\x00" * 10))
    with pytest.raises(SourceError, match="encoding"):
        image_to_rgb(Ns(encoding="yuv422", height=2, width=3, step=9, data=b"\x00" * 18))


def test_ros2_says_clearly_when_rclpy_is_absent(tmp_path):
    """Where rclpy cannot be imported (a lab's venv without the wheels), every entry point says so in one line."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "sys.modules['rclpy'] = None  # as if rclpy were not installed\n"
        "from dvstear.cli.main import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    args = ["record", "--source", "ros2", "--rig", str(tmp_path), "--out", str(tmp_path / "x.mcap")]
    done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done
    assert "ROS 2 is not available" in done.stderr and "make setup" in done.stderr
    assert not (tmp_path / "x").exists()
