"""ROS 2 backend (rclpy): the client calls, with the QoS of the dVRK's own ROS 2 nodes.

Everything a ROS backend does is in :mod:`dvstear.sources.ros_common`, written once over
:class:`~dvstear.sources.ros_common.RosClient`; this module is rclpy's side of it. rclpy is imported
only here. ``make setup`` installs ROS 2 Jazzy's rclpy and message packages from their PyPI wheels
into ``.venv``; a lab with a sourced Jazzy workspace (``source /opt/ros/jazzy/setup.bash``) uses its
own rclpy instead (see the README).

A process has one rclpy node per ``ROS_DOMAIN_ID`` (each in its own context, spun in a background
thread): the domain is read from the environment when a source, publisher or the twin's node is
made, so tests running side by side on different domains never hear each other.
"""

from __future__ import annotations

import atexit
import importlib
import os
import sys
import threading
from collections.abc import Callable
from typing import Any

from dvstear.sources.base import SourceError
from dvstear.sources.contract import QOS_LATCHED, QOS_SENSOR, Topic
from dvstear.sources.ros_common import RosClient, RosImagePublisher, RosRobotSource, RosVideoSource

__all__ = [
    "Ros2Client",
    "Ros2ImagePublisher",
    "Ros2RobotSource",
    "Ros2VideoSource",
    "domain_id",
    "qos_profile",
    "require_rclpy",
]

_lock = threading.Lock()
_nodes: dict[int, tuple[Any, Any, threading.Thread]] = {}  # domain -> (node, executor, spin thread)


def _spin(executor: Any) -> None:
    try:
        executor.spin()
    except Exception:  # the context was shut down (process exit): the thread ends
        return


def require_rclpy() -> Any:
    if "rospy" in sys.modules:
        raise SourceError(
            "this process already uses ROS 1 (rospy is loaded); ROS 1 and ROS 2 cannot share a process: "
            "run the ROS 2 part in its own"
        )
    try:
        import rclpy
    except ImportError as exc:
        raise SourceError(
            "ROS 2 is not available (no rclpy in this environment): `make setup` installs ROS 2 Jazzy's rclpy "
            "wheels into .venv; elsewhere `source /opt/ros/jazzy/setup.bash` before running dvstear"
        ) from exc
    return rclpy


def domain_id() -> int:
    """``ROS_DOMAIN_ID`` from the environment (0 when unset), checked."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0"
    try:
        value = int(text)
    except ValueError:
        raise SourceError(f"ROS_DOMAIN_ID={text!r} is not a number (0 to 232)") from None
    if not 0 <= value <= 232:
        raise SourceError(f"ROS_DOMAIN_ID={value} is outside 0 to 232")
    return value


def qos_profile(qos: str, depth: int = 1) -> Any:
    """The rclpy QoS profile for a contract QoS string (history keep-last ``depth``)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if qos == QOS_SENSOR else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if qos == QOS_LATCHED else DurabilityPolicy.VOLATILE,
    )


def _node(domain: int, name: str) -> Any:
    """This process's node on ``domain`` (made once, in its own context, spun in a daemon thread)."""
    rclpy = require_rclpy()
    with _lock:
        entry = _nodes.get(domain)
        if entry is not None:
            return entry[0]
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        ctx = Context()
        # dvstear handles SIGINT/SIGTERM itself (recordings are closed cleanly): rclpy must not
        rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(name, context=ctx)
        executor = _executor(ctx)
        executor.add_node(node)
        thread = threading.Thread(target=_spin, args=(executor,), name=f"rclpy-domain-{domain}", daemon=True)
        thread.start()
        if not _nodes:
            atexit.register(_shutdown)
        _nodes[domain] = (node, executor, thread)
        return node


def _executor(ctx: Any) -> Any:
    # rclpy's MultiThreadedExecutor takes about 19 of the console's 100 messages a second per topic on
    # this 2-core machine (the rest wait in the reader's history, 2 s late, then are lost); the
    # single-threaded one takes all of them, about 3 ms after their stamp (benchmarks/bench_ros.py).
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=ctx)


def _shutdown() -> None:
    """Stop every node's executor, its thread and its context at exit (rclpy aborts the process if a
    spinning thread is still inside its C++ wait when the interpreter finalises)."""
    with _lock:
        for node, executor, thread in list(_nodes.values()):
            try:
                executor.shutdown(timeout_sec=1.0)
                thread.join(timeout=2.0)
                node.destroy_node()
                node.context.try_shutdown()
            except Exception:  # exiting anyway: nothing to report to
                pass
        _nodes.clear()


def _cls(topic: Topic) -> Any:
    module, name = topic.ros2_module
    return getattr(importlib.import_module(module), name)


class Ros2Client(RosClient):
    """rclpy: the process's node on this ``ROS_DOMAIN_ID``, QoS from the contract."""

    label = "ROS 2"

    def __init__(self, node_name: str = "dvstear", domain: int | None = None) -> None:
        self.domain = domain_id() if domain is None else domain
        self.node = _node(self.domain, node_name)

    def message_class(self, topic: Topic) -> Any:
        return _cls(topic)

    def subscribe(self, topic: Topic, callback: Callable[[Any], None], depth: int) -> Any:
        return self.node.create_subscription(_cls(topic), topic.name, callback, qos_profile(topic.qos, depth))

    def unsubscribe(self, handle: Any) -> None:
        self.node.destroy_subscription(handle)

    def advertise(self, topic: Topic, depth: int) -> Any:
        return self.node.create_publisher(_cls(topic), topic.name, qos_profile(topic.qos, depth))

    def unadvertise(self, handle: Any) -> None:
        # a reliable publisher destroyed at once may take its last messages with it: wait (bounded)
        # until every subscriber has acknowledged them (at once when they have; a subscriber on a
        # starved machine took over 2 s for the last AR frame)
        import contextlib

        from rclpy.duration import Duration

        with contextlib.suppress(Exception):  # best effort (a best-effort QoS publisher has nothing to wait for)
            handle.wait_for_all_acked(Duration(seconds=10))
        self.node.destroy_publisher(handle)

    def publish(self, handle: Any, msg: Any) -> None:
        handle.publish(msg)

    def subscriber_counts(self, handle: Any, topic: Topic) -> tuple[int, int]:
        return int(handle.get_subscription_count()), int(self.node.count_subscribers(topic.name))

    def set_stamp(self, header: Any, stamp_ns: int) -> None:
        header.stamp.sec, header.stamp.nanosec = stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000

    def ok(self) -> bool:
        return bool(self.node.context.ok())

    def topic_info(self) -> dict[str, list[dict[str, Any]]]:
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

        out: dict[str, list[dict[str, Any]]] = {}
        for name, types in self.node.get_topic_names_and_types():
            infos = []
            for info in self.node.get_publishers_info_by_topic(name):
                q = info.qos_profile
                infos.append(
                    {
                        "type": info.topic_type,
                        "node": info.node_name,
                        "reliability": "reliable" if q.reliability == ReliabilityPolicy.RELIABLE else "best_effort",
                        "durability": "transient_local"
                        if q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                        else "volatile",
                    }
                )
            out[name] = infos or [{"type": t} for t in types]
        return out


class Ros2RobotSource(RosRobotSource):
    """The console's robot topics over ROS 2."""

    def __init__(self, psms: tuple[str, ...] = ("PSM1", "PSM3"), ecm: str = "ECM", rate_hz: float = 100.0) -> None:
        super().__init__(Ros2Client(), psms, ecm, rate_hz)


class Ros2VideoSource(RosVideoSource):
    """The stereo endoscope's image and camera_info topics over ROS 2."""

    def __init__(self, rig: str = "jhu_daVinci", compressed: bool = False, wait_info_s: float = 10.0) -> None:
        super().__init__(Ros2Client(), rig, compressed, wait_info_s)


class Ros2ImagePublisher(RosImagePublisher):
    """AR images out over ROS 2."""

    def __init__(self, rig: str = "jhu_daVinci") -> None:
        super().__init__(Ros2Client(), rig)
