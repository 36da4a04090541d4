"""``dvstear play`` (ghosts over live video) and ``dvstear bench`` (compositing speed)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dvstear.cli.common import UsageError, add_source_options, other_robot_option, print_json, source_config


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "play",
        help="replay a recording as ghost instruments over the live stereo video",
        description="Replays a task-frame recording as semi-transparent ghosts over the stereo endoscope video, "
        "at the novice's pace. With --source sim the twin provides robot and video (setup B by default).",
    )
    p.add_argument("recording", type=Path, help="a dvstear recording (bag folder or .mcap)")
    add_source_options(p, twin_setup="B", twin_seed=1, fps=15.0, performer="novice")
    p.add_argument("--no-publish", action="store_true", help="ROS: do not publish /<rig>/{left,right}/image_ar")
    p.add_argument("--rig", type=Path, help="rig folder (cameras, hand-eye, API correction) for the registration")
    other_robot_option(p)
    p.add_argument(
        "--oracle",
        action="store_true",
        help="twin only, no rig: register with the twin's true calibration (said in the report)",
    )
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (0.25x to 2x typical; any positive value)")
    p.add_argument("--start", help="start at a segment name (start, half_way, ...) or a time in seconds")
    p.add_argument("--duration", type=float, help="seconds of video to play (default: to the end)")
    p.add_argument("--loop", action="store_true", help="loop the recording")
    p.add_argument("--hide", action="append", default=[], help="hide a PSM or a part (PSM1, PSM3/shaft)")
    p.add_argument("--opacity", type=float, help="scale every part's opacity (0..2)")
    p.add_argument("--cad", action="append", default=[], help="PSMx=description.yaml: a lab's own meshes")
    p.add_argument("--msaa", type=int, default=4, help="multisampling (0 for the fastest compositing)")
    _add_layer_scale(p)
    p.add_argument(
        "--ghost",
        choices=("expert", "rcm"),
        default="expert",
        help="expert: the recorded instrument as it was (the paper's); rcm: the expert's tool pose held by this "
        "robot's own arm, its shaft through this PSM's remote centre of motion (warning colour where out of reach)",
    )
    p.add_argument(
        "--ecm-tracking",
        choices=("kinematic", "visual", "fused"),
        default="kinematic",
        help="where the task is seen from as the endoscope moves: kinematic (the ECM's kinematics, the paper's), "
        "visual (the markers in view, every frame), fused (the kinematics corrected by the markers)",
    )
    p.add_argument(
        "--spread",
        action="store_true",
        help="a consensus recording (dvstear consensus): draw how far its demonstrations spread as a translucent "
        "tube along the ghost's tip path",
    )
    p.add_argument("--validate", action="store_true", help="also draw the live instruments (calibration check)")
    p.add_argument("--out", type=Path, help="folder for left.mp4, right.mp4, side_by_side.mp4")
    p.add_argument("--window", action="store_true", help="show a live window (needs a display)")
    p.add_argument("--json", action="store_true", help="print statistics as JSON at the end")
    p.set_defaults(func=run_play)

    b = sub.add_parser("bench", help="measure speed")
    bsub = b.add_subparsers(dest="bench", required=True, metavar="{composite,sim,play}")
    bp = bsub.add_parser("play", help="the playback loop, video source to AR output, per stage")
    bp.add_argument("--resolutions", default="960x540,1920x1080", help="comma-separated sizes per eye")
    bp.add_argument("--frames", type=int, default=60)
    bp.add_argument("--output", choices=["mp4", "none"], default="mp4")
    bp.add_argument("--json", action="store_true")
    bp.set_defaults(func=run_bench_play)
    sm = bsub.add_parser(
        "sim", help="the twin's stereo video: the fast renderer and the canvas one, ECM still and moving"
    )
    sm.add_argument("--resolutions", default="960x540,1920x1080", help="comma-separated sizes per eye")
    sm.add_argument("--frames", type=int, default=20, help="frames per timed batch (fast renderer)")
    sm.add_argument("--old-frames", type=int, default=4, help="frames per timed batch (canvas renderer)")
    sm.add_argument("--no-old", action="store_true", help="skip the canvas renderer")
    sm.add_argument("--json", action="store_true")
    sm.set_defaults(func=run_bench_sim)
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


def run_bench_play(args: argparse.Namespace) -> int:
    from dvstear.sim.endoscope import parse_resolution
    from dvstear.sim.playback_bench import bench_play

    docs = {}
    for r in args.resolutions.split(","):
        w, h = parse_resolution(r)
        docs[f"{w}x{h}"] = bench_play(frames=args.frames, width=w, height=h, output=args.output)
    if args.json:
        print_json(docs)
        return 0
    for size, d in docs.items():
        lat = d["latency_ms"]
        stages = ", ".join(f"{k} {v['median']:.1f} (p99 {v['p99']:.1f})" for k, v in lat.items())
        print(f"{size}: {d['stereo_fps']:.1f} stereo frames/s; ms per frame: {stages}  [{d['gl_renderer']}]")
    return 0


def run_bench_sim(args: argparse.Namespace) -> int:
    import sys

    from dvstear.sim.bench import bench_sim
    from dvstear.sim.endoscope import parse_resolution

    sizes = tuple(parse_resolution(r) for r in args.resolutions.split(","))
    doc = bench_sim(
        sizes,
        frames=args.frames,
        old_frames=args.old_frames,
        old=not args.no_old,
        progress=lambda m: print(m, file=sys.stderr, flush=True),
    )
    if args.json:
        print_json(doc)
        return 0
    print(f"twin stereo video, {doc['gl_renderer']} ({doc['machine']}); stereo frames/s")
    for label, d in (("endoscope still ", doc), ("endoscope moving", doc["moving"])):
        for size, fps in d["stereo_fps"].items():
            old = d.get("old_stereo_fps", {}).get(size)
            extra = f"   canvas {old:6.1f}   x{fps / old:.1f}" if old else ""
            print(f"  {label} {size:>10s}: fast {fps:6.1f}{extra}")
    return 0


def run_bench_composite(args: argparse.Namespace) -> int:
    from dvstear.sim.endoscope import parse_resolution
    from dvstear.sim.playback_bench import bench_composite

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


def run_play(args: argparse.Namespace) -> int:
    from dvstear.backends import open_sources
    from dvstear.calibration.rig import Rig
    from dvstear.playback.session import PlaybackOptions, PlaybackSession
    from dvstear.recording.reader import read_recording
    from dvstear.tasks.definition import task_from_dict

    if not args.speed > 0:
        raise UsageError("--speed must be positive")
    kind, cfg = source_config(args)  # a bad --source is said before anything is read
    from dvstear.cli.record import check_rig_or_oracle

    check_rig_or_oracle(args, kind)
    rec = read_recording(args.recording)
    cad = {}
    for item in args.cad:
        if "=" not in item:
            raise UsageError(f"--cad expects PSMx=description.yaml, got {item!r}")
        k, v = item.split("=", 1)
        cad[k] = v
    from dvstear.errors import DvstearError
    from dvstear.playback.session import start_of
    from dvstear.playback.trajectory import GhostTrajectory

    try:
        start_of(args.start, GhostTrajectory.from_recording(rec))
    except DvstearError as exc:
        raise UsageError(f"--{exc}") from None
    if args.spread and not any(t.endswith("/consensus_spread") for t in rec.joints):
        raise UsageError(
            f"--spread: {args.recording} is not a consensus recording (no /PSMx/consensus_spread); "
            "make one with dvstear consensus"
        )
    task = task_from_dict(rec.metadata["task"], source=f"{args.recording} (metadata)")  # the recorded task
    cfg.task = task if kind != "sim" else task.name
    if kind in ("ros1", "ros2") and cfg.psms is None:
        cfg.psms = GhostTrajectory.from_recording(rec).psms
    options = PlaybackOptions(
        other_robot=args.other_robot,
        speed=args.speed,
        loop=args.loop,
        start=args.start,
        psms=tuple(args.psm) if args.psm else None,
        hidden=set(args.hide),
        opacity_scale=args.opacity,
        cad=cad,
        msaa=args.msaa,
        layer_scale=args.layer_scale,
        validate=args.validate,
        out=args.out,
        fps=args.fps,
        window=args.window,
        publish=not args.no_publish,
        ghost=args.ghost,
        ecm_tracking=args.ecm_tracking,
        spread=args.spread,
    )
    if options.loop and not args.duration and not args.window:
        raise UsageError("--loop needs --duration (or --window, to quit from)")
    with open_sources(kind, cfg) as sources:
        if args.oracle:
            sys.stderr.write("--oracle: registering with the twin's true calibration (said in the report)\n")
        session = PlaybackSession(sources, rec, Rig(args.rig) if args.rig else None, options)

        def progress(i: int, n: int) -> None:
            if i % 30 == 0 and not args.json:
                print(f"frame {i}" + (f"/{n}" if n else ""), flush=True)

        from dvstear.signals import stop_on_signals

        def stop() -> None:
            session.player.stop_requested = True

        with stop_on_signals(stop) as interrupted:
            doc = session.run(args.duration, progress=progress)
    if interrupted.requested:
        doc["stopped_by"] = interrupted.signal_name
        sys.stderr.write(
            f"stopped by {interrupted.signal_name}: "
            + (", ".join(f"wrote {v}" for v in doc.get("videos", {}).values()) or "no video was being written")
            + "\n"
        )
    if args.json:
        print_json(doc)
    else:
        s = doc["playback"]
        print(
            f"played {s['frames']} frames ({s['composited']} with ghosts, "
            f"{s['frames_without_ecm_pose']} without an ECM "
            f"pose); compositing {s['compose_ms_median']:.1f} ms median"
        )
        for p, v in doc.get("follow", {}).items():
            lag = "no lag: the ghost stood still" if v["lag_s"] is None else f"lag {v['lag_s']:.2f} s"
            print(
                f"follow {p}: {v['error_mm']['mean']:.1f} mm from the ghost on average ({lag}), "
                f"p95 {v['error_mm']['p95']:.1f}"
            )
        if "tracking" in doc:
            t = doc["tracking"]
            print(
                f"{doc['ecm_tracking']} ECM tracking: markers read on {100 * t['measured_fraction']:.0f} % of frames, "
                f"held on {100 * t['held_fraction']:.0f} %, outliers {100 * t['rejected_fraction']:.0f} %"
            )
        for p, v in doc.get("rcm_reach", {}).items():
            print(
                f"rcm ghost {p}: out of reach by {v['angle_deg']['mean']:.1f} deg mean "
                f"({v['angle_deg']['max']:.1f} max), {v['position_mm']['max']:.2f} mm max; "
                f"warning colour {100 * v['warned_fraction']:.0f} % of frames"
            )
        for p, v in doc.get("validation", {}).items():
            print(f"live {p} against the twin's truth: {v['task_mm_mean']:.2f} mm, {v['px_mean']:.2f} px")
        for v in doc.get("videos", {}).values():
            print(f"wrote {v}")
    return 130 if interrupted.signal_name == "SIGINT" else 143 if interrupted.requested else 0
