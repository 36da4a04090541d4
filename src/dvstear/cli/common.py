"""Helpers shared by the CLI commands: number lists, pose dicts, JSON printing."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from dvstear.errors import DvstearError
from dvstear.geometry.transforms import check_transform, pq_xyzw_from_transform, transform_from_pq_xyzw


class UsageError(DvstearError):
    """Bad command-line input (reported as one line, exit code 2)."""


def parse_numbers(text: str, what: str) -> np.ndarray:
    """``"0.1, -0.2,3"`` -> array; raises :class:`UsageError` naming ``what`` on bad input."""
    parts = [p for p in text.replace(";", ",").replace(" ", ",").split(",") if p]
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise UsageError(f'{what}: expected comma-separated numbers, got "{text}"') from None
    if values.size == 0 or not np.isfinite(values).all():
        raise UsageError(f'{what}: expected finite numbers, got "{text}"')
    return values


def parse_pose(text: str) -> np.ndarray:
    """A pose as ``x,y,z,qx,qy,qz,qw`` (metres, quaternion xyzw) or 16 numbers of a row-major 4x4."""
    values = parse_numbers(text, "--pose")
    if values.size == 7:
        return transform_from_pq_xyzw(values[:3], values[3:])
    if values.size == 16:
        return check_transform(values.reshape(4, 4), name="--pose")
    raise UsageError(f"--pose: expected 7 numbers (x,y,z,qx,qy,qz,qw) or 16 (4x4 row-major), got {values.size}")


def pose_dict(a_T_b: ArrayLike) -> dict[str, Any]:
    """``{"matrix": 4x4, "translation_m": [x, y, z], "quat_xyzw": [x, y, z, w]}``."""
    arr = np.asarray(a_T_b, dtype=np.float64)
    t, q = pq_xyzw_from_transform(arr)
    return {"matrix": arr.tolist(), "translation_m": t.tolist(), "quat_xyzw": q.tolist()}


def print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")


def format_pose(a_T_b: ArrayLike, label: str) -> str:
    arr = np.asarray(a_T_b, dtype=np.float64)
    t, q = pq_xyzw_from_transform(arr)
    rows = "\n".join("    [" + ", ".join(f"{v: .6f}" for v in row) + "]" for row in arr)
    return (
        f"{label}\n"
        f"  translation: x={t[0] * 1e3:.3f} mm, y={t[1] * 1e3:.3f} mm, z={t[2] * 1e3:.3f} mm\n"
        f"  quaternion (x, y, z, w): {q[0]:.6f}, {q[1]:.6f}, {q[2]:.6f}, {q[3]:.6f}\n"
        f"  matrix:\n{rows}"
    )


# --- the source options every command that reads a robot or its video shares ---------------------


def add_source_options(
    p: Any,
    twin_setup: str = "A",
    twin_seed: int = 0,
    resolution: str = "960x540",
    fps: float = 30.0,
    performer: str = "expert",
) -> None:
    """``--source`` and the options of each kind (ROS names, the twin's setup, a recording's path)."""
    from dvstear.backends import SOURCE_KINDS

    p.add_argument("--source", default="sim", help=f"robot and video source: {', '.join(SOURCE_KINDS)}")
    g = p.add_argument_group("ROS sources (ros1, ros2)")
    g.add_argument("--rig-name", default="jhu_daVinci", help="stereo rig name in /<rig>/left/image_raw")
    g.add_argument("--ecm-name", default="ECM", help="the ECM's arm name")
    g.add_argument("--compressed", action="store_true", help="subscribe to image_raw/compressed")
    g.add_argument("--psm", action="append", help="a PSM to use (repeatable; default PSM1 and PSM3)")
    g.add_argument("--tool", default="LARGE_NEEDLE_DRIVER:420006[1]", help="the instruments' tool key")
    g.add_argument("--setup-name", default="lab", help="a name for this cart setup, kept in recordings")
    g.add_argument(
        "--console",
        type=Path,
        help="the dVRK console's configuration (console-*.json): its arms' serial numbers are kept in the rig and "
        "in recordings, and a rig made on another robot is refused",
    )
    t = p.add_argument_group("the simulated twin (sim)")
    t.add_argument("--setup", default=twin_setup, help=f"twin cart setup (A, B, C; default {twin_setup})")
    t.add_argument("--seed", type=int, default=twin_seed, help="twin seed")
    t.add_argument("--resolution", default=resolution, help="twin video resolution per eye")
    t.add_argument("--fps", type=float, default=fps, help="twin video rate")
    t.add_argument("--realtime", action="store_true", help="run the twin on the live clock (like a robot)")
    t.add_argument("--performer", choices=("expert", "novice"), default=performer, help="who moves the twin")
    add_errors_option(t)
    r = p.add_argument_group("a recording as the source (recording)")
    r.add_argument("--from", dest="from_recording", type=Path, help="the recording to replay as the robot")
    r.add_argument(
        "--replay-speed", type=float, help="replay at this multiple of real time (default: as fast as it is read)"
    )


def add_executor_options(p: Any) -> None:
    """``--workers N`` (local Dask worker processes) and ``--scheduler tcp://HOST:8786`` (a cluster)."""
    p.add_argument("--workers", type=int, help="local Dask worker processes (default: one per core)")
    p.add_argument(
        "--scheduler",
        help="run on the Dask cluster of this scheduler (tcp://HOST:8786: `dask scheduler`, `dask worker ...`); "
        "the output folder must be one every worker sees",
    )


def executor_config(args: Any) -> Any:
    """The :class:`~dvstear.parallel.ExecutorConfig` of :func:`add_executor_options`."""
    from dvstear.parallel import ExecutorConfig

    workers = getattr(args, "workers", None)
    if workers is not None and workers < 1:
        raise UsageError("--workers must be at least 1")
    scheduler = getattr(args, "scheduler", None)
    if scheduler is not None and "://" not in scheduler:
        raise UsageError(f"--scheduler: {scheduler!r} is not an address (tcp://HOST:8786)")
    return ExecutorConfig(workers=workers, scheduler=scheduler)


def other_robot_option(p: Any) -> None:
    """``--other-robot``: use a rig made on another robot (other serial numbers, other instruments)."""
    p.add_argument(
        "--other-robot",
        action="store_true",
        help="use (or write into) a rig made on another robot or with other instruments; without it such a rig "
        "is refused (the serials come from --console on ROS, the twin's robot seed on sim)",
    )


def error_profile_name(value: str) -> str:
    """An argparse type: a profile :meth:`dvstear.sim.errors.ErrorModel.profile` knows, else a clear error."""
    import argparse

    from dvstear.errors import DvstearError
    from dvstear.sim.errors import ErrorModel

    try:
        ErrorModel.profile(value)
    except DvstearError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc
    return value


def add_errors_option(p: Any) -> None:
    """``--errors none|rigid|realistic|hurried|only:SOURCE|without:SOURCE``: the twin's error profile
    (``dvstear.sim.errors``); the sources listed are the module's own, so the help cannot drift."""
    from dvstear.sim.errors import PROFILES, SOURCES

    p.add_argument(
        "--errors",
        type=error_profile_name,
        default="realistic",
        metavar="PROFILE",
        help=f"the twin's error profile: {', '.join(PROFILES)} (default realistic: the robot's physics, "
        "the endoscope's optics per session, video latency, a careful operator's touches; rigid: setup-joint "
        "offsets only; hurried: realistic with a hurried operator); or only:SOURCE / without:SOURCE, one "
        f"source of the realistic profile alone or removed (SOURCE: {', '.join(SOURCES)})",
    )


def error_model(args: Any) -> Any:
    from dvstear.sim.errors import ErrorModel

    return ErrorModel.profile(getattr(args, "errors", "realistic"))


def source_config(args: Any, **overrides: Any) -> tuple[str, Any]:
    """(kind, :class:`~dvstear.backends.SourceConfig`) from the options of :func:`add_source_options`."""
    from dvstear.backends import SourceConfig, check_kind
    from dvstear.sim.endoscope import parse_resolution
    from dvstear.sources.base import SourceError

    try:
        kind = check_kind(args.source)
    except SourceError as exc:
        raise UsageError(str(exc)) from None
    if kind == "recording" and args.from_recording is None:
        raise UsageError("--source recording needs --from RECORDING (the recording to replay)")
    if args.replay_speed is not None and not args.replay_speed > 0:
        raise UsageError("--replay-speed must be positive")
    if not args.fps > 0:
        raise UsageError("--fps must be positive")
    cfg = SourceConfig(
        psms=tuple(args.psm) if args.psm else None,
        ecm=args.ecm_name,
        console=getattr(args, "console", None),
        rig_name=args.rig_name,
        compressed=args.compressed,
        tool=args.tool,
        setup_name=args.setup_name,
        setup=args.setup,
        seed=args.seed,
        resolution=parse_resolution(args.resolution),
        video_fps=args.fps,
        realtime=args.realtime,
        performer=args.performer,
        errors=getattr(args, "errors", "realistic"),
        recording=args.from_recording,
        replay_speed=args.replay_speed,
    )
    for k, v in overrides.items():
        setattr(cfg, k, v)
    return kind, cfg
