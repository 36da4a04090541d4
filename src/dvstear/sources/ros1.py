"""ROS 1 backend (rospy, Debian's ``python3-rospy``): the client calls, nothing else.

Everything a ROS backend does is in :mod:`dvstear.sources.ros_common`, written once over
:class:`~dvstear.sources.ros_common.RosClient`; this module is rospy's side of it. The node connects
to the master named by ``ROS_MASTER_URI``, like any ROS node; without a reachable master every entry
point says so instead of hanging.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dvstear.sources.base import SourceError
from dvstear.sources.contract import QOS_LATCHED, Topic
from dvstear.sources.ros_common import RosClient, RosImagePublisher, RosRobotSource, RosVideoSource

__all__ = ["Ros1Client", "Ros1ImagePublisher", "Ros1RobotSource", "Ros1VideoSource", "init_node", "message_class"]


#: ROS 1 message packages whose names ROS 2 uses too (a .venv with the ROS 2 wheels holds both).
SHARED_PACKAGE_NAMES = ("std_msgs", "sensor_msgs", "geometry_msgs", "rosgraph_msgs")


def _rospy() -> Any:
    """rospy, with the ROS 1 message packages from rospy's own installation.

    ROS 1 and ROS 2 name their message packages alike (``std_msgs``...), and a virtual environment
    with the ROS 2 wheels finds ROS 2's first; ROS 1's are imported from where rospy lives (Debian's
    dist-packages, or a sourced Noetic workspace). One process speaks one ROS version: after ROS 2's
    packages are loaded this refuses, and the other way round (:mod:`dvstear.sources.ros2`).
    """
    if "rospy" in sys.modules:
        return sys.modules["rospy"]
    spec = importlib.util.find_spec("rospy")
    if spec is None or not spec.submodule_search_locations:
        raise SourceError(
            "ROS 1 is not available (no rospy): `make setup` installs Debian's python3-rospy and makes it visible "
            "to .venv; elsewhere source /opt/ros/noetic/setup.bash"
        )
    ros1_root = str(Path(next(iter(spec.submodule_search_locations))).parent)
    for name in SHARED_PACKAGE_NAMES:
        mod = sys.modules.get(name)
        if mod is not None and not str(getattr(mod, "__file__", "") or "").startswith(ros1_root):
            raise SourceError(
                f"this process already uses ROS 2 ({name} from {Path(mod.__file__ or '?').parent}); "
                "ROS 1 and ROS 2 cannot share a process: run the ROS 1 part in its own"
            )
    import numpy  # noqa: F401 - these stay the environment's own, not ROS 1's installation's
    import yaml  # noqa: F401

    sys.path.insert(0, ros1_root)
    try:
        import rospy

        for name in SHARED_PACKAGE_NAMES:
            importlib.import_module(f"{name}.msg")
    except ImportError as exc:
        raise SourceError(
            f"ROS 1 is incomplete in {ros1_root} ({exc}); install python3-rospy and its messages"
        ) from exc
    finally:
        sys.path.remove(ros1_root)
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
    _rospy()  # the ROS 1 message packages, not ROS 2's of the same names
    module, name = topic.ros1_module
    return getattr(importlib.import_module(module), name)


class Ros1Client(RosClient):
    """rospy: one node per process (``init_node``), latched publishers where the contract is transient-local."""

    label = "ROS 1"

    def __init__(self, node_name: str = "dvstear") -> None:
        self.rospy = init_node(node_name)

    def message_class(self, topic: Topic) -> Any:
        return message_class(topic)

    def subscribe(self, topic: Topic, callback: Callable[[Any], None], depth: int) -> Any:
        kw: dict[str, Any] = {"queue_size": depth}
        if topic.role == "video":
            kw["buff_size"] = 2**26  # whole 1080p stereo images, not cut into the default 64 KiB
        return self.rospy.Subscriber(topic.name, message_class(topic), callback, **kw)

    def unsubscribe(self, handle: Any) -> None:
        handle.unregister()

    def advertise(self, topic: Topic, depth: int) -> Any:
        return self.rospy.Publisher(topic.name, message_class(topic), queue_size=depth, latch=topic.qos == QOS_LATCHED)

    def unadvertise(self, handle: Any) -> None:
        # rospy sends from a queue per subscriber and drops what is still queued on unregister: the
        # last AR frames of a playback would never arrive. Wait (bounded) until the queues are empty.
        import time

        deadline = time.monotonic() + 2.0
        impl = getattr(handle, "impl", None)
        while impl is not None and time.monotonic() < deadline:
            if not any(getattr(c, "_queue", None) for c in list(getattr(impl, "connections", []))):
                time.sleep(0.05)  # the message just taken from a queue is being written
                break
            time.sleep(0.01)
        handle.unregister()

    def publish(self, handle: Any, msg: Any) -> None:
        handle.publish(msg)

    def set_stamp(self, header: Any, stamp_ns: int) -> None:
        header.stamp = self.rospy.Time(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)

    def subscriber_counts(self, handle: Any, topic: Topic) -> tuple[int, int]:
        import rosgraph

        _, subscribers, _ = rosgraph.Master("/dvstear").getSystemState()
        nodes: list[str] = next((n for name, n in subscribers if name == topic.name), [])
        return int(handle.get_num_connections()), len(nodes)

    def ok(self) -> bool:
        return not self.rospy.is_shutdown()

    def topic_info(self) -> dict[str, list[dict[str, Any]]]:
        import rosgraph

        published = rosgraph.Master("/dvstear").getPublishedTopics("")
        return {name: [{"type": typ}] for name, typ in published}


class Ros1RobotSource(RosRobotSource):
    """The console's robot topics over ROS 1."""

    def __init__(self, psms: tuple[str, ...] = ("PSM1", "PSM3"), ecm: str = "ECM", rate_hz: float = 100.0) -> None:
        super().__init__(Ros1Client(), psms, ecm, rate_hz)


class Ros1VideoSource(RosVideoSource):
    """The stereo endoscope's image and camera_info topics over ROS 1."""

    def __init__(self, rig: str = "jhu_daVinci", compressed: bool = False, wait_info_s: float = 10.0) -> None:
        super().__init__(Ros1Client(), rig, compressed, wait_info_s)


class Ros1ImagePublisher(RosImagePublisher):
    """AR images out over ROS 1."""

    def __init__(self, rig: str = "jhu_daVinci") -> None:
        super().__init__(Ros1Client(), rig)
