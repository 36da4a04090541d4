"""One factory for every source: the simulated twin, ROS 1, ROS 2 and recordings.

Every command and library workflow that reads a robot or its video opens it here::

    with open_sources("ros2", SourceConfig(psms=("PSM1", "PSM3"))) as src:
        src.robot.read()          # RobotSource
        src.video.read()          # VideoSource (None for a recording without video)
        src.ar_output()           # FrameSink for the AR images (ROS: /<rig>/{left,right}/image_ar)
        src.timing()              # per-stream messages, missed samples, latency

An unknown kind is a :class:`~dvstear.sources.base.SourceError` naming the valid ones; nothing
falls back to the twin when another source was asked for.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from dvstear.sources.base import FrameSink, ManualClock, MonotonicClock, RobotSource, SourceError, VideoSource

if TYPE_CHECKING:
    from dvstear.sim.twin import DVRKTwin
    from dvstear.sources.ros_common import RosClient
    from dvstear.tasks.definition import TaskDefinition

__all__ = ["SOURCE_KINDS", "SourceConfig", "Sources", "check_kind", "open_sources", "ros_client"]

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


def open_sources(kind: str, config: SourceConfig | None = None) -> Sources:
    """The robot and video sources of ``kind`` (``sim``, ``ros1``, ``ros2`` or ``recording``), not yet started."""
    cfg = config or SourceConfig()
    check_kind(kind)
    if kind == "sim":
        return _sim(cfg)
    if kind == "recording":
        return _recording(cfg)
    return _ros(kind, cfg)


def _task(cfg: SourceConfig) -> TaskDefinition:
    from dvstear.tasks.definition import TaskDefinition, load_task

    return cfg.task if isinstance(cfg.task, TaskDefinition) else load_task(cfg.task)


def _sim(cfg: SourceConfig) -> Sources:
    from dvstear.sim import DVRKTwin, SimRobotSource, SimVideoSource
    from dvstear.sim.endoscope import EndoscopeConfig
    from dvstear.sim.errors import ErrorModel
    from dvstear.sim.expert import EXPERT, NOVICE

    if cfg.twin is not None:
        twin = cfg.twin
    else:
        if cfg.performer not in ("expert", "novice"):
            raise SourceError(f"unknown performer {cfg.performer!r} (expert or novice)")
        w, h = cfg.resolution
        kwargs: dict[str, Any] = {
            "task": _task(cfg),
            "setup": cfg.setup,
            "seed": cfg.seed,
            "performer": NOVICE if cfg.performer == "novice" else EXPERT,
            "endoscope": EndoscopeConfig(width=w, height=h),
            "error_model": ErrorModel.profile(cfg.errors),
        }
        twin = DVRKTwin(**{**kwargs, **cfg.twin_overrides})  # an override (a study's performer) wins
    clock = MonotonicClock() if cfg.realtime else ManualClock(twin.epoch_ns)
    robot = SimRobotSource(twin, clock=clock, rate_hz=cfg.robot_rate_hz)
    video = SimVideoSource(twin, clock=clock, rate_hz=cfg.video_fps) if cfg.video else None
    psms = twin.psm_names if cfg.psms is None else tuple(cfg.psms)
    tools = {p: twin.cart.psm(p).tool.key for p in twin.psm_names}
    robot.serials = twin.serials
    return Sources("sim", robot, video, psms, tools, twin.setup.name, task=twin.task, twin=twin)


def _recording(cfg: SourceConfig) -> Sources:
    from dvstear.recording.reader import read_recording
    from dvstear.sources.recording import RecordingRobotSource, RecordingVideoSource
    from dvstear.tasks.definition import task_from_dict

    if cfg.recording is None:
        raise SourceError("the recording source needs a recording (a bag folder or .mcap file)")
    rec = read_recording(cfg.recording)
    robot = RecordingRobotSource(rec, speed=cfg.replay_speed)
    video = None
    if cfg.video and rec.images:
        video = RecordingVideoSource(rec, clock=robot.clock)
    psms = tuple(a for a in robot.arms if a != "ECM") if cfg.psms is None else tuple(cfg.psms)
    task = (
        task_from_dict(rec.metadata["task"], source=f"{cfg.recording} (metadata)") if "task" in rec.metadata else None
    )
    tools = dict(rec.metadata.get("tools") or {})
    robot.serials = {str(k): str(v) for k, v in (rec.metadata.get("serials") or {}).items()}
    setup = str(rec.metadata.get("setup") or Path(str(cfg.recording)).stem)
    return Sources("recording", robot, video, psms, tools, setup, task=task)


def _ros(kind: str, cfg: SourceConfig) -> Sources:
    from dvstear.sources.ros_common import RosRobotSource, RosVideoSource

    client = ros_client(kind)
    psms = tuple(cfg.psms or ("PSM1", "PSM3"))
    robot = RosRobotSource(client, psms=psms, ecm=cfg.ecm)
    if cfg.console is not None:
        from dvstear.kinematics.config import console_serials

        robot.serials = console_serials(cfg.console)
    video = RosVideoSource(client, rig=cfg.rig_name, compressed=cfg.compressed) if cfg.video else None
    task = _task(cfg) if cfg.task is not None else None
    return Sources(
        kind,
        robot,
        video,
        psms,
        dict.fromkeys(psms, cfg.tool),
        cfg.setup_name,
        task=task,
        client=client,
        rig_name=cfg.rig_name,
    )
