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

from pathlib import Path
from typing import TYPE_CHECKING, Any

from dvstear.sources.base import ManualClock, MonotonicClock, SourceError
from dvstear.sources.bundle import SOURCE_KINDS, SourceConfig, Sources, check_kind, ros_client

if TYPE_CHECKING:
    from dvstear.tasks.definition import TaskDefinition

__all__ = ["SOURCE_KINDS", "SourceConfig", "Sources", "check_kind", "open_sources", "ros_client"]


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
    from functools import partial

    from dvstear.sim.collision import SerialCollisionEmitter
    from dvstear.sim.oracle import oracle_calibration

    def circuit(now_ns: Any) -> SerialCollisionEmitter:
        # the emulated Arduino lives in the twin's time (100 Hz of it, however fast the twin runs)
        return SerialCollisionEmitter(twin.in_contact, clock=now_ns, contact_many=twin.in_contact_many)

    return Sources(
        "sim",
        robot,
        video,
        psms,
        tools,
        twin.setup.name,
        task=twin.task,
        twin=twin,
        oracle=partial(oracle_calibration, twin),
        collision_circuit=circuit if twin.task.wire_chaser is not None else None,
    )


def _recording(cfg: SourceConfig) -> Sources:
    from dvstear.recording.reader import read_recording
    from dvstear.recording.source import RecordingRobotSource, RecordingVideoSource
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
