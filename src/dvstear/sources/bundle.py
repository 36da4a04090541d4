"""What a source is opened with and what it opens: :class:`SourceConfig`, :class:`Sources`.

The seam every consumer sees (recording, playback, calibration, the app); the factory that builds
them for each kind (the twin, ROS 1, ROS 2, recordings) is :func:`dvstear.backends.open_sources`,
above every backend.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, Any

from dvstear.sources.base import FrameSink, RobotSource, SourceError, VideoSource

if TYPE_CHECKING:
    from dvstear.chain import TaskCalibration
    from dvstear.sim.twin import DVRKTwin
    from dvstear.sources.ros_common import RosClient
    from dvstear.tasks.definition import TaskDefinition

__all__ = ["SOURCE_KINDS", "SourceConfig", "Sources", "check_kind", "ros_client"]

#: What ``--source`` accepts.
SOURCE_KINDS = ("sim", "ros1", "ros2", "recording")


def check_kind(kind: str) -> str:
    """``kind`` if it is a source kind, else a one-line error listing the valid ones."""
    if kind not in SOURCE_KINDS:
        raise SourceError(f"unknown source {kind!r}: valid sources are {', '.join(SOURCE_KINDS)}")
    return kind


def ros_client(kind: str, node_name: str = "dvstear") -> RosClient:
    """The ROS client of ``kind`` (``ros1`` or ``ros2``)."""
    if kind == "ros1":
        from dvstear.sources.ros1 import Ros1Client

        return Ros1Client(node_name)
    if kind == "ros2":
        from dvstear.sources.ros2 import Ros2Client

        return Ros2Client(node_name)
    raise SourceError(f"{kind!r} is not a ROS source (ros1 or ros2)")


@dataclass
class SourceConfig:
    """What a source needs; each kind uses its part and ignores the rest.

    ROS (``ros1``, ``ros2``): ``psms``, ``ecm``, ``rig_name``, ``compressed``. The twin (``sim``):
    ``task``, ``setup``, ``seed``, ``performer`` (``expert`` or ``novice``), ``errors`` (the error
    profile), ``resolution`` (per eye),
    ``video_fps``, ``realtime`` (the live clock instead of simulated time) and ``twin_overrides``
    (``script``, ``ecm_moves``... of :class:`~dvstear.sim.twin.DVRKTwin`). A recording:
    ``recording`` (path) and ``replay_speed`` (None: as fast as read; 1.0: real time).
    """

    psms: tuple[str, ...] | None = None
    ecm: str = "ECM"
    #: the dVRK console's configuration file (its arms' serial numbers): a rig is checked against them
    console: str | os.PathLike[str] | None = None
    rig_name: str = "jhu_daVinci"
    compressed: bool = False
    tool: str = "LARGE_NEEDLE_DRIVER:420006[1]"
    setup_name: str = "lab"
    video: bool = True
    # the twin
    task: str | TaskDefinition = "wire-chaser"
    setup: str = "A"
    seed: int = 0
    performer: str = "expert"
    #: the twin's error profile (none, rigid, realistic: ``dvstear.sim.errors``)
    errors: str = "realistic"
    resolution: tuple[int, int] = (960, 540)
    video_fps: float = 30.0
    #: the twin's kinematics rate (the dVRK's console publishes at 100 Hz or more)
    robot_rate_hz: float = 100.0
    realtime: bool = False
    twin_overrides: dict[str, Any] = field(default_factory=dict)
    #: a twin made by the caller (an evaluation that needs its truth): used as it is, the options above ignored
    twin: DVRKTwin | None = None
    # a recording
    recording: str | os.PathLike[str] | None = None
    replay_speed: float | None = None


@dataclass
class Sources:
    """An opened robot source, its video, where AR images go, and what they are about.

    ``task`` is the task the source is set up for (the twin's, or the one given; None for ROS when
    none was given), ``tools`` the instrument per PSM, ``twin`` the simulated robot (``sim`` only;
    its truth is for evaluation, never for calibration).
    """

    kind: str
    robot: RobotSource
    video: VideoSource | None
    psms: tuple[str, ...]
    tools: dict[str, str]
    setup_name: str
    task: TaskDefinition | None = None
    twin: DVRKTwin | None = None
    client: RosClient | None = None
    #: the twin's true calibration for a session without a rig (``--oracle``), supplied by the
    #: twin's backend: ``oracle(robot, video, psms) -> TaskCalibration``; None for every other source
    oracle: Callable[[RobotSource, VideoSource, tuple[str, ...]], TaskCalibration] | None = None
    #: the twin's collision circuit as an emulated Arduino on a pseudo-terminal (a wire chaser on
    #: the twin): ``collision_circuit(now_ns) -> emitter`` (``.start()``, ``.port``, ``.stop()``)
    collision_circuit: Callable[[Callable[[], int]], Any] | None = None
    rig_name: str = "jhu_daVinci"
    _outputs: list[FrameSink] = field(default_factory=list, repr=False)

    @property
    def is_live(self) -> bool:
        """A robot (ROS), not a simulation or a file."""
        return self.kind in ("ros1", "ros2")

    def require_video(self) -> VideoSource:
        if self.video is None:
            raise SourceError(f"the {self.kind} source has no video (a recording made without --video?)")
        return self.video

    def ar_output(self) -> FrameSink | None:
        """The AR image output of this source: ``/<rig>/{left,right}/image_ar`` on ROS, None elsewhere."""
        if self.client is None:
            return None
        from dvstear.sources.ros_common import RosImagePublisher

        out = RosImagePublisher(self.client, self.rig_name)
        self._outputs.append(out)
        return out

    def timing(self) -> dict[str, dict[str, float]]:
        return self.robot.timing()

    def start(self) -> None:
        self.robot.start()
        if self.video is not None:
            self.video.start()

    def stop(self) -> None:
        try:
            for out in self._outputs:
                out.close()
            self._outputs.clear()
            if self.video is not None:
                self.video.stop()
        finally:
            self.robot.stop()

    def __enter__(self) -> Sources:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
