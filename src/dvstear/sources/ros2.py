"""ROS 2 backend (rclpy): the same contract as ROS 1, with the QoS of the dVRK's own ROS 2 nodes.

rclpy is imported only here, when a ROS 2 source is made; where it is missing (Debian 12 has no
ROS 2) :func:`require_rclpy` says so clearly. Subscriptions are built from
:func:`dvstear.sources.contract.contract` and fed to the same assemblers as ROS 1
(:mod:`dvstear.sources.ros_common`), so names, types, frames and conversions cannot drift.
"""

from __future__ import annotations

import importlib
import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.sources.base import RobotMessage, RobotSource, SourceError, StereoFrame, VideoSource
from dvstear.sources.contract import QOS_LATCHED, QOS_SENSOR, Topic, contract
from dvstear.sources.ros_common import RobotAssembler, StereoAssembler, WallClock

__all__ = ["Ros2ImagePublisher", "Ros2RobotSource", "Ros2VideoSource", "qos_profile", "require_rclpy"]

_node_lock = threading.Lock()
_node: Any = None


def require_rclpy() -> Any:
    try:
        import rclpy
    except ImportError as exc:
        raise SourceError(
            "ROS 2 is not available (no rclpy in this environment): on Ubuntu 24.04 install ROS 2 Jazzy and "
            "`source /opt/ros/jazzy/setup.bash` before running dvstear; Debian 12 has no ROS 2 (use --source ros1)"
        ) from exc
    return rclpy


def qos_profile(qos: str) -> Any:
    """The rclpy QoS profile for a contract QoS string."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.BEST_EFFORT if qos == QOS_SENSOR else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if qos == QOS_LATCHED else DurabilityPolicy.VOLATILE,
    )


def _shared_node() -> Any:
    """One rclpy node per process, spun in a background thread."""
    global _node
    rclpy = require_rclpy()
    with _node_lock:
        if _node is None:
            if not rclpy.ok():
                rclpy.init()
            from rclpy.executors import MultiThreadedExecutor

            _node = rclpy.create_node("dvstear")
            executor = MultiThreadedExecutor()
            executor.add_node(_node)
            threading.Thread(target=executor.spin, daemon=True).start()
        return _node


def _cls(topic: Topic) -> Any:
    module, name = topic.ros2_module
    return getattr(importlib.import_module(module), name)


class Ros2RobotSource(RobotSource):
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
        node = _shared_node()
        a = self.assembler
        for t in contract(self.psms, self.ecm):
            if t.role == "robot":
                cb = {"measured_cp": a.on_measured_cp, "measured_js": a.on_measured_js, "jaw": a.on_jaw}[t.field]
                # keep-last 1 would drop samples between our reads: the assembler queues them instead
                q = qos_profile(t.qos)
                q.depth = 100
                self._subs.append(node.create_subscription(_cls(t), t.name, lambda m, arm=t.arm, f=cb: f(arm, m), q))
            elif t.role == "button":
                self._subs.append(
                    node.create_subscription(
                        _cls(t), t.name, lambda m, b=t.field: a.on_button(b, m), qos_profile(t.qos)
                    )
                )

    def stop(self) -> None:
        node = _node
        for s in self._subs:
            node.destroy_subscription(s)
        self._subs.clear()

    def _read(self, timeout_s: float) -> list[RobotMessage]:
        if not self._subs:
            raise SourceError("the ROS 2 robot source is not started (use start() or a with block)")
        return self.assembler.drain(timeout_s)

    def timing(self) -> dict[str, dict[str, float]]:
        return self.assembler.timing.summary()


class Ros2VideoSource(VideoSource):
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
        node = _shared_node()
        a = self.assembler
        for t in contract((), rig=self.rig, compressed=self.compressed):
            if t.role == "video":
                self._subs.append(
                    node.create_subscription(_cls(t), t.name, lambda m, e=t.field: a.on_image(e, m), qos_profile(t.qos))
                )
            elif t.role == "camera_info":
                self._subs.append(
                    node.create_subscription(_cls(t), t.name, lambda m, e=t.field: a.on_info(e, m), qos_profile(t.qos))
                )

    @property
    def cameras(self) -> tuple[CameraModel, CameraModel]:
        return self.assembler.wait_cameras(self.wait_info_s, self.rig)

    def read(self, timeout_s: float = 0.5) -> StereoFrame | None:
        if not self._subs:
            raise SourceError("the ROS 2 video source is not started (use start() or a with block)")
        return self.assembler.read(timeout_s)

    def stop(self) -> None:
        for s in self._subs:
            _node.destroy_subscription(s)
        self._subs.clear()


class Ros2ImagePublisher:
    def __init__(self, rig: str = "jhu_daVinci") -> None:
        node = _shared_node()
        self._pubs = {
            t.field: (node.create_publisher(_cls(t), t.name, qos_profile(t.qos)), _cls(t))
            for t in contract((), rig=rig)
            if t.role == "output"
        }
        self.published = 0

    def write(self, stamp_ns: int, left: NDArray[np.uint8], right: NDArray[np.uint8]) -> None:
        for eye, img in (("left", left), ("right", right)):
            pub, cls = self._pubs[eye]
            m = cls()
            m.header.stamp.sec, m.header.stamp.nanosec = stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000
            m.height, m.width = img.shape[:2]
            m.encoding, m.is_bigendian, m.step = "rgb8", 0, img.shape[1] * 3
            m.data = np.ascontiguousarray(img).tobytes()
            pub.publish(m)
        self.published += 1

    def close(self) -> None:
        pass
