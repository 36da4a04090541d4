"""The ROS sources' joining of an arm's topics into samples (no ROS: messages as plain objects).

On a busy machine each topic's callback runs when its thread gets the interpreter, so a pose can
come after the joint states of later ticks. Whatever the order of arrival, each arm's samples leave
in stamp order and every pose that came is either in them or counted missed.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from dvstear.sources.base import ManualClock
from dvstear.sources.ros_common import RobotAssembler

PERIOD = 10_000_000


def _header(stamp):
    return SimpleNamespace(stamp=SimpleNamespace(secs=stamp // 1_000_000_000, nsecs=stamp % 1_000_000_000))


def _cp(stamp):
    pose = SimpleNamespace(
        position=SimpleNamespace(x=0.0, y=0.0, z=stamp * 1e-12), orientation=SimpleNamespace(x=0, y=0, z=0, w=1)
    )
    return SimpleNamespace(header=_header(stamp), pose=pose)


def _js(stamp):
    return SimpleNamespace(header=_header(stamp), name=["a", "b"], position=[0.1, 0.2])


def _run(order):
    """Feed ("cp"|"js", stamp) in ``order``, draining after each; (stamps out in order of leaving, assembler)."""
    a = RobotAssembler(ManualClock(1), 100.0)
    out = []
    for kind, stamp in order:
        (a.on_measured_cp if kind == "cp" else a.on_measured_js)("ECM", (_cp if kind == "cp" else _js)(stamp))
        out += [m.stamp_ns for m in a.drain(0.0)]
    return out, a


def test_in_order_arrival_joins_every_sample():
    t0 = 5_000_000_000
    order = [(k, t0 + i * PERIOD) for i in range(20) for k in ("js", "cp")]
    out, a = _run(order)
    assert out == [t0 + i * PERIOD for i in range(20)]
    assert a.timing.summary()["/ECM/measured_cp"]["missed"] == 0


def test_poses_behind_the_joint_states_leave_in_order():
    """The pose topic's callback starves for four ticks (each topic still arrives in its own order):
    the joint states of ticks 5-8 come before the poses of ticks 5-8. Every tick leaves, in order
    (before, tick 5 left after tick 6 and a recorder dropped it without a word)."""
    t0 = 5_000_000_000
    ticks = [t0 + i * PERIOD for i in range(14)]
    order = [(k, t) for t in ticks[:5] for k in ("js", "cp")]
    order += [("js", t) for t in ticks[5:9]] + [("cp", t) for t in ticks[5:9]]
    order += [(k, t) for t in ticks[9:] for k in ("js", "cp")]
    out, a = _run(order)
    assert out == ticks
    assert a.timing.summary()["/ECM/measured_cp"]["missed"] == 0


def test_a_pose_after_a_newer_sample_is_counted_missed():
    """A pose whose tick already left (a newer sample went out with the latest joints): counted, not sent."""
    t0 = 5_000_000_000
    a = RobotAssembler(ManualClock(1), 100.0)
    for t in (t0, t0 + PERIOD):
        a.on_measured_js("ECM", _js(t))
        a.on_measured_cp("ECM", _cp(t))
    a._emit("ECM", t0, {"cp": np.eye(4), "js": (("a",), np.zeros(1))})  # as if its partner came after
    assert [m.stamp_ns for m in a.drain(0.0)] == [t0, t0 + PERIOD]
    assert a.too_late == 1
    assert a.timing.summary()["/ECM/measured_cp"]["missed"] == 1


def test_a_pose_waiting_for_its_joints_goes_before_a_newer_sample():
    """The joint state of tick 3 never comes: its pose leaves (with the latest joints) before tick 4's."""
    t0 = 5_000_000_000
    ticks = [t0 + i * PERIOD for i in range(8)]
    order = []
    for i, t in enumerate(ticks):
        order.append(("cp", t))
        if i != 3:
            order.append(("js", t))
    out, a = _run(order)
    assert out == ticks
    assert a.joined_late == 1
    assert a.timing.summary()["/ECM/measured_cp"]["missed"] == 0


def _image(stamp, w, h, sender=None):
    msg = SimpleNamespace(header=_header(stamp), height=h, width=w, encoding="rgb8", step=3 * w, data=bytes(3 * w * h))
    if sender is not None:
        msg._connection_header = {"callerid": sender}
    return msg


def _stereo():
    from dvstear.camera.model import CameraModel
    from dvstear.sources.ros_common import StereoAssembler

    a = StereoAssembler(ManualClock(1))
    K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
    a.cameras = {eye: CameraModel(640, 360, K, np.zeros(5), name=eye) for eye in ("left", "right")}
    return a


def test_two_cameras_images_of_different_sizes_are_never_a_pair():
    """A second camera on the topics (a 320x180 twin still winding down) whose image meets ours by stamp."""
    a = _stereo()
    t = 5_000_000_000
    a.on_image("left", _image(t, 640, 360))
    a.on_image("right", _image(t + 1_000_000, 320, 180))
    assert a.read(0.0) is None
    assert a.foreign == 1
    a.on_image("left", _image(t + 200_000_000, 640, 360))
    a.on_image("right", _image(t + 200_000_000, 640, 360))
    frame = a.read(0.0)
    assert frame is not None and frame.left.shape == frame.right.shape == (360, 640, 3)


def test_over_ros1_the_two_eyes_come_from_one_node():
    a = _stereo()
    t = 5_000_000_000
    a.on_image("left", _image(t, 640, 360, "/dvstear_twin_1"))
    a.on_image("right", _image(t + 2_000_000, 640, 360, "/dvstear_twin_2"))  # another twin's, within 5 ms
    assert a.read(0.0) is None
    a.on_image("right", _image(t, 640, 360, "/dvstear_twin_1"))
    frame = a.read(0.0)
    assert frame is not None and frame.stamp_ns == t


def test_a_second_camera_is_dropped_while_the_first_sends_and_followed_once_it_is_silent():
    """The ROS 1 registration's "frames disagree ... 220 px": a 320x180 twin winding down beside the
    640x360 one of the next test; its frames among ours were registered with our intrinsics."""
    from dvstear.sources.base import ManualClock

    a = _stereo()
    clock = a.clock
    assert isinstance(clock, ManualClock)
    t = 5_000_000_000
    got = []
    for k in range(6):
        s = t + k * 200_000_000
        for eye in ("left", "right"):
            a.on_image(eye, _image(s, 640, 360, "/twin_new"))
        for eye in ("left", "right"):
            a.on_image(eye, _image(s + 50_000_000, 320, 180, "/twin_old"))
        while (f := a.read(0.0)) is not None:
            got.append(f.left.shape[:2])
    assert got == [(360, 640)] * 6
    assert a.foreign == 6
    # the first camera stops; once it has been silent for a second the other one is followed
    clock.advance(2_000_000_000)
    for eye in ("left", "right"):
        a.on_image(eye, _image(t + 3_000_000_000, 320, 180, "/twin_old"))
    f = a.read(0.0)
    assert f is not None and f.left.shape[:2] == (180, 320)
    assert a.camera_id == ("/twin_old", (320, 180))
