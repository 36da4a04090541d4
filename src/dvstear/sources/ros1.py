"""ROS 1 backend (rospy, Debian's ``python3-rospy``): the dVRK console's topics as sources, AR images out.

Topics, types and frames come from :mod:`dvstear.sources.contract`; assembly and timing from
:mod:`dvstear.sources.ros_common`. The node connects to the master named by ``ROS_MASTER_URI``,
like any ROS node; without a reachable master every entry point says so instead of hanging.
"""

from __future__ import annotations

import importlib
import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.sources.base import RobotMessage, RobotSource, SourceError, StereoFrame, VideoSource
from dvstear.sources.contract import Topic, contract
from dvstear.sources.ros_common import RobotAssembler, StereoAssembler, WallClock

__all__ = ["Ros1ImagePublisher", "Ros1RobotSource", "Ros1VideoSource", "init_node", "message_class"]


def _rospy() -> Any:
    try:
        import rospy
    except ImportError as exc:
        raise SourceError(
            "ROS 1 is not available (no rospy): `make setup` installs Debian's python3-rospy and makes it visible "
            "to .venv; elsewhere source /opt/ros/noetic/setup.bash"
        ) from exc
    return rospy


def init_node(name: str = "dvstear") -> Any:
    """Initialise this process's ROS 1 node once (anonymous name); checks the master first."""
    rospy = _rospy()
    import rosgraph

    if rospy.core.is_initialized():
        return rospy
    uri = os.environ.get("ROS_MASTER_URI", "http://localhost:11311")
    if not rosgraph.is_master_online(master_uri=uri):
        raise SourceError(f"no ROS master at {uri} (start roscore, or set ROS_MASTER_URI)")
    rospy.init_node(name, anonymous=True, disable_signals=True)
    return rospy


def message_class(topic: Topic) -> Any:
    module, name = topic.ros1_module
    return getattr(importlib.import_module(module), name)


class Ros1RobotSource(RobotSource):
    """``/PSMx/measured_cp``, ``/PSMx/measured_js``, ``/PSMx/jaw/measured_js``, ``/ECM/...`` and the pedals."""

    def __init__(self, psms: tuple[str, ...] = ("PSM1", "PSM3"), ecm: str = "ECM", rate_hz: float = 100.0) -> None:
        super().__init__()
        self.psms, self.ecm = psms, ecm
        self.arms = (ecm, *psms)
        self._clock = WallClock()
        self.assembler = RobotAssembler(self._clock, rate_hz)
        self._subs: list[Any] = []

    @property
    def clock(self) -> WallClock:
        return self._clock

    def start(self) -> None:
        if self._subs:
            return
        rospy = init_node()
        a = self.assembler
        for t in contract(self.psms, self.ecm):
            if t.role == "robot":
                cb = {"measured_cp": a.on_measured_cp, "measured_js": a.on_measured_js, "jaw": a.on_jaw}[t.field]
                self._subs.append(
                    rospy.Subscriber(t.name, message_class(t), lambda m, arm=t.arm, f=cb: f(arm, m), queue_size=200)
                )
            elif t.role == "button":
                self._subs.append(
                    rospy.Subscriber(t.name, message_class(t), lambda m, b=t.field: a.on_button(b, m), queue_size=20)
                )

    def stop(self) -> None:
        for s in self._subs:
            s.unregister()
        self._subs.clear()

    def _read(self, timeout_s: float) -> list[RobotMessage]:
        if not self._subs:
            raise SourceError("the ROS 1 robot source is not started (use start() or a with block)")
        return self.assembler.drain(timeout_s)

    def timing(self) -> dict[str, dict[str, float]]:
        """Per stream: messages, samples missed at the nominal rate, latency stamp -> arrival (ms)."""
        return self.assembler.timing.summary()


class Ros1VideoSource(VideoSource):
    """Stereo frames from ``/<rig>/{left,right}/image_raw`` (or ``.../compressed``) and ``camera_info``."""

    def __init__(self, rig: str = "jhu_daVinci", compressed: bool = False, wait_info_s: float = 10.0) -> None:
        self.rig, self.compressed, self.wait_info_s = rig, compressed, wait_info_s
        self._clock = WallClock()
        self.assembler = StereoAssembler(self._clock)
        self._subs: list[Any] = []

    @property
    def clock(self) -> WallClock:
        return self._clock

    def start(self) -> None:
        if self._subs:
            return
        rospy = init_node()
        a = self.assembler
        for t in contract((), rig=self.rig, compressed=self.compressed):
            if t.role == "video":
                self._subs.append(
                    rospy.Subscriber(
                        t.name, message_class(t), lambda m, e=t.field: a.on_image(e, m), queue_size=2, buff_size=2**26
                    )
                )
            elif t.role == "camera_info":
                self._subs.append(rospy.Subscriber(t.name, message_class(t), lambda m, e=t.field: a.on_info(e, m)))

    @property
    def cameras(self) -> tuple[CameraModel, CameraModel]:
        return self.assembler.wait_cameras(self.wait_info_s, self.rig)

    def read(self, timeout_s: float = 0.5) -> StereoFrame | None:
        if not self._subs:
            raise SourceError("the ROS 1 video source is not started (use start() or a with block)")
        return self.assembler.read(timeout_s)

    def stop(self) -> None:
        for s in self._subs:
            s.unregister()
        self._subs.clear()


class Ros1ImagePublisher:
    """AR frames out on ``/<rig>/left/image_ar`` and ``/<rig>/right/image_ar`` (rgb8), stamped as their input."""

    def __init__(self, rig: str = "jhu_daVinci") -> None:
        rospy = init_node()
        self._rospy = rospy
        self._pubs = {}
        for t in contract((), rig=rig):
            if t.role == "output":
                self._pubs[t.field] = (rospy.Publisher(t.name, message_class(t), queue_size=2), message_class(t))
        self.published = 0

    def _msg(self, cls: Any, stamp_ns: int, img: NDArray[np.uint8]) -> Any:
        m = cls()
        m.header.stamp = self._rospy.Time(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        m.height, m.width = img.shape[:2]
        m.encoding, m.is_bigendian, m.step = "rgb8", 0, img.shape[1] * 3
        m.data = np.ascontiguousarray(img).tobytes()
        return m

    def write(self, stamp_ns: int, left: NDArray[np.uint8], right: NDArray[np.uint8]) -> None:
        for eye, img in (("left", left), ("right", right)):
            pub, cls = self._pubs[eye]
            pub.publish(self._msg(cls, stamp_ns, img))
        self.published += 1

    def close(self) -> None:
        for pub, _ in self._pubs.values():
            pub.unregister()
