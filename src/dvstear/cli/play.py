"""``dvstear play`` (ghosts over live video) and ``dvstear bench`` (compositing speed)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dvstear.cli.common import UsageError, print_json


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "play",
        help="replay a recording as ghost instruments over the live stereo video",
        description="Replays a task-frame recording as semi-transparent ghosts over the stereo endoscope video, "
        "at the novice's pace. With --source sim the twin provides robot and video (setup B by default).",
    )
    p.add_argument("recording", type=Path, help="a dvstear recording (bag folder or .mcap)")
    from dvstear.cli.record import add_source_options

    add_source_options(p)
    p.add_argument("--no-publish", action="store_true", help="ROS: do not publish /<rig>/{left,right}/image_ar")
    p.add_argument("--rig", type=Path, help="rig folder (cameras, hand-eye, API correction) for the registration")
    p.add_argument("--setup", default="B", help="twin setup (sim)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--performer", choices=("novice", "expert"), default="novice", help="who moves the twin (sim)")
    p.add_argument("--resolution", default="960x540", help="twin video resolution (sim)")
    p.add_argument("--fps", type=float, default=15.0, help="twin video rate (sim)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (0.25x to 2x typical; any positive value)")
    p.add_argument("--psm", action="append", help="show only this PSM (repeatable; default all)")
    p.add_argument("--start", help="start at a segment name (start, half_way, ...) or a time in seconds")
    p.add_argument("--duration", type=float, help="seconds of video to play (default: to the end)")
    p.add_argument("--loop", action="store_true", help="loop the recording")
    p.add_argument("--hide", action="append", default=[], help="hide a PSM or a part (PSM1, PSM3/shaft)")
    p.add_argument("--opacity", type=float, help="scale every part's opacity (0..2)")
    p.add_argument("--cad", action="append", default=[], help="PSMx=description.yaml: a lab's own meshes")
    p.add_argument("--msaa", type=int, default=4, help="multisampling (0 for the fastest compositing)")
    _add_layer_scale(p)
    p.add_argument("--validate", action="store_true", help="also draw the live instruments (calibration check)")
    p.add_argument("--out", type=Path, help="folder for left.mp4, right.mp4, side_by_side.mp4")
    p.add_argument("--window", action="store_true", help="show a live window (needs a display)")
    p.add_argument("--json", action="store_true", help="print statistics as JSON at the end")
    p.set_defaults(func=run_play)

    b = sub.add_parser("bench", help="measure speed")
    bsub = b.add_subparsers(dest="bench", required=True, metavar="{composite}")
    c = bsub.add_parser("composite", help="compositing both ghosts onto stereo frames: ours, a baseline, a copy")
    c.add_argument("--frames", type=int, default=300)
    c.add_argument("--baseline-frames", type=int, default=30)
    c.add_argument("--resolution", default="1920x1080")
    c.add_argument("--msaa", type=int, default=0)
    _add_layer_scale(c)
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=run_bench_composite)


def layer_scale(value: str) -> int | str:
    """``--layer-scale``: auto, 1 or 2."""
    if value == "auto":
        return value
    if value in ("1", "2"):
        return int(value)
    raise argparse.ArgumentTypeError(f"expected auto, 1 or 2, got {value!r}")


def _add_layer_scale(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--layer-scale",
        type=layer_scale,
        default="auto",
        help="ghost layer at full (1) or half (2) resolution; auto: half above 1280 px wide",
    )


def run_bench_composite(args: argparse.Namespace) -> int:
    from dvstear.playback.bench import bench_composite
    from dvstear.sim.endoscope import parse_resolution

    w, h = parse_resolution(args.resolution)
    doc = bench_composite(
        frames=args.frames,
        width=w,
        height=h,
        samples=args.msaa,
        baseline_frames=args.baseline_frames,
        layer_scale=args.layer_scale,
    )
    if args.json:
        print_json(doc)
        return 0
    print(f"{w}x{h} stereo, {doc['gl_renderer']}, MSAA {doc['msaa_samples']}, layer scale {doc['layer_scale']}")
    print(
        f"ours:     {doc['stereo_fps']:8.1f} stereo frames/s (latency median {doc['latency_ms']['median']:.2f} ms, "
        f"p99 {doc['latency_ms']['p99']:.2f} ms)"
    )
    print(f"baseline: {doc['baseline_stereo_fps']:8.1f} stereo frames/s (full-frame render + float blend)")
    print(f"copy:     {doc['copy_stereo_fps']:8.1f} stereo frames/s (the two frames copied, nothing else)")
    print(f"tiles cover {100 * doc['tile_fraction_of_frame_mean']:.1f} % of each frame on average")
    return 0


def _start(arg: str | None, traj) -> int | None:  # type: ignore[no-untyped-def]
    if arg is None:
        return None
    for name, stamp in traj.segments:
        if name == arg:
            return stamp
    try:
        return traj.start_ns + int(float(arg) * 1e9)
    except ValueError:
        names = [n for n, _ in traj.segments]
        raise UsageError(f"--start {arg!r} is neither a segment of this recording ({names}) nor seconds") from None


def run_play(args: argparse.Namespace) -> int:
    import time

    from dvstear.calibration.rig import Rig
    from dvstear.playback.clock import PlaybackClock
    from dvstear.playback.compositor import Compositor
    from dvstear.playback.outputs import StereoMp4Output, WindowOutput
    from dvstear.playback.player import Player
    from dvstear.playback.trajectory import GhostTrajectory
    from dvstear.recording.reader import read_recording
    from dvstear.recording.session import oracle_calibration, session_calibration
    from dvstear.render.ghost import GhostStyle
    from dvstear.sim import DVRKTwin, SimRobotSource, SimVideoSource
    from dvstear.sim.endoscope import EndoscopeConfig, parse_resolution
    from dvstear.sim.expert import EXPERT, NOVICE
    from dvstear.sources.base import ManualClock

    if not (args.speed > 0):
        raise UsageError("--speed must be positive")
    rec = read_recording(args.recording)
    traj = GhostTrajectory.from_recording(rec)
    psms = tuple(args.psm) if args.psm else traj.psms
    cad = {}
    for item in args.cad:
        if "=" not in item:
            raise UsageError(f"--cad expects PSMx=description.yaml, got {item!r}")
        k, v = item.split("=", 1)
        cad[k] = v
    style = GhostStyle(hidden=set(args.hide))
    if args.opacity is not None:
        style.opacity = {k: min(1.0, v * args.opacity) for k, v in style.opacity.items()}

    twin = None
    if args.source == "sim":
        w, h = parse_resolution(args.resolution)
        twin = DVRKTwin(
            task=rec.metadata.get("task", {}).get("name", "wire-chaser"),
            setup=args.setup,
            seed=args.seed,
            performer=NOVICE if args.performer == "novice" else EXPERT,
            endoscope=EndoscopeConfig(width=w, height=h),
        )
        clock = ManualClock(twin.epoch_ns)
        robot = SimRobotSource(twin, clock=clock)
        video = SimVideoSource(twin, clock=clock, rate_hz=args.fps)
        task, live_psms = twin.task, twin.psm_names
    else:
        robot, video, task, live_psms = _ros_sources(args, rec, traj)
    with robot, video:
        if args.rig:
            rig = Rig(args.rig)
            cal, _ = session_calibration(rig, robot, video, task, live_psms)
            cams = (rig.camera("left"), rig.camera("right"))
        else:
            sys.stderr.write("no --rig: using the twin's true calibration (demo only)\n")
            cal = oracle_calibration(twin, robot, video, live_psms)
            cams = video.cameras
        live_cams = video.cameras
        w, h = live_cams[0].size
        if cams[0].size != (w, h):
            cams = (cams[0].scaled(w, h), cams[1].scaled(w, h))
        pclock = PlaybackClock(
            traj.start_ns, traj.end_ns, speed=args.speed, loop=args.loop, segments=tuple(traj.segments)
        )
        comp = Compositor(
            traj,
            cal,
            cams,
            style=style,
            psms=psms,
            cad=cad or None,
            samples=args.msaa,
            layer_scale=args.layer_scale,
        )
        start = _start(args.start, traj)
        outputs: list = []
        if args.out:
            outputs.append(StereoMp4Output(args.out, w, h, args.fps))
        if args.window:
            outputs.append(WindowOutput(on_key=lambda k: _key(k, pclock, player)))
        if args.source == "ros1" and not args.no_publish:
            from dvstear.sources.ros1 import Ros1ImagePublisher

            outputs.append(Ros1ImagePublisher(args.rig_name))
        validator = None
        if args.validate:
            from dvstear.playback.validation import LiveValidator

            geos = {p: traj.tracks[p].geometry for p in live_psms if p in traj.tracks}
            fiducials = {k: v for k, v in task.fiducials.items()} if hasattr(task, "fiducials") else None
            validator = LiveValidator(cal, cams, geos, fiducials, ctx=comp.renderer.ctx)

        def on_frame(frame, rec_ns, images):  # type: ignore[no-untyped-def]
            if validator is not None:
                cart_T_ecm = player.ecm.at(frame.stamp_ns)
                states = {p: s for p in validator.psms if (s := robot.latest(p)) is not None}
                if cart_T_ecm is not None:
                    validator.draw(images[0], images[1], cart_T_ecm, states)
                    if twin is not None:
                        validation.append(
                            validator.errors_against_truth(cart_T_ecm, states, twin.evaluation(), frame.stamp_ns)
                        )

        validation: list = []
        player = Player(video, robot, comp, pclock, outputs, on_frame=on_frame)
        if start is not None:
            pclock.cue(start)
        frames = int(args.duration * args.fps) if args.duration else None
        if frames is None and args.loop and not args.window:
            raise UsageError("--loop needs --duration (or --window, to quit from)")
        t0 = time.monotonic()
        try:
            stats = player.run(
                max_frames=frames,
                progress=lambda i, n: (
                    print(f"frame {i}" + (f"/{n}" if n else ""), flush=True) if i % 30 == 0 and not args.json else None
                ),
            )
        finally:
            player.close()
            comp.release()
    doc = {"playback": stats.summary(), "wall_s": time.monotonic() - t0, "speed": args.speed, "psms": list(psms)}
    if args.out:
        doc["videos"] = {k: str(v) for k, v in outputs[0].paths.items()}
    if validation:
        import numpy as np

        doc["validation"] = {
            p: {
                "task_mm_mean": float(np.mean([v[p]["task_mm"] for v in validation if p in v])),
                "px_mean": float(np.mean([np.mean(list(v[p]["px"].values())) for v in validation if p in v])),
            }
            for p in live_psms
            if any(p in v for v in validation)
        }
    if hasattr(robot, "timing"):
        doc["robot_timing"] = robot.timing()
    if args.json:
        print_json(doc)
    else:
        s = doc["playback"]
        print(
            f"played {s['frames']} frames ({s['composited']} with ghosts, "
            f"{s['frames_without_ecm_pose']} without an ECM "
            f"pose); compositing {s['compose_ms_median']:.1f} ms median"
        )
        for p, v in doc.get("validation", {}).items():
            print(f"live {p} against the twin's truth: {v['task_mm_mean']:.2f} mm, {v['px_mean']:.2f} px")
        for v in doc.get("videos", {}).values():
            print(f"wrote {v}")
    return 0


def _ros_sources(args: argparse.Namespace, rec, traj):  # type: ignore[no-untyped-def]
    if args.source == "ros2":
        from dvstear.sources.ros2 import Ros2RobotSource, Ros2VideoSource, require_rclpy

        require_rclpy()
        robot_cls, video_cls = Ros2RobotSource, Ros2VideoSource
    else:
        from dvstear.sources.ros1 import Ros1RobotSource, Ros1VideoSource

        robot_cls, video_cls = Ros1RobotSource, Ros1VideoSource
    if not args.rig:
        raise UsageError(f"--source {args.source} needs --rig (this robot's cameras, hand-eye and API correction)")
    from dvstear.tasks.definition import task_from_dict

    task = task_from_dict(rec.metadata["task"], source=f"{args.recording} (metadata)")  # the recorded task
    psms = tuple(args.psm) if args.psm else traj.psms
    return (
        robot_cls(psms=psms, ecm=args.ecm_name),
        video_cls(rig=args.rig_name, compressed=args.compressed),
        task,
        psms,
    )


def _key(key: str, clock, player) -> None:  # type: ignore[no-untyped-def]
    now = player.last_stamp_ns
    speeds = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
    if key == " ":
        clock.toggle_pause(now)
    elif key == ".":
        clock.step(33_000_000, now)
    elif key == ",":
        clock.step(-33_000_000, now)
    elif key == "]":
        clock.next_segment(now)
    elif key == "[":
        clock.previous_segment(now)
    elif key in "+=":
        clock.set_speed(min([s for s in speeds if s > clock.speed] or [2.0]), now)
    elif key == "-":
        clock.set_speed(max([s for s in speeds if s < clock.speed] or [0.25]), now)
    elif key == "q":
        player.stop_requested = True
