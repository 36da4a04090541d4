"""``dvstear sim``: the simulated dVRK twin (snapshots, error statistics)."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from dvstear.cli.common import UsageError, add_errors_option, error_model, print_json
from dvstear.sim.endoscope import EndoscopeConfig, parse_resolution
from dvstear.sim.expert import EXPERT, NOVICE
from dvstear.sim.setups import SETUP_NAMES
from dvstear.sim.twin import DVRKTwin
from dvstear.tasks.definition import BUILTIN_TASKS


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "sim",
        help="the simulated dVRK twin",
        description="Tools around the twin; `dvstear sim --ros1` (or `--ros2`) runs it as a ROS node "
        "publishing the console's topics.",
    )
    ssub = parser.add_subparsers(dest="sim_command", required=False, metavar="{snapshot,calibration-images,errors}")

    def twin_options(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--task", default="wire-chaser", help=f"built-in task ({', '.join(BUILTIN_TASKS)}) or a task YAML file"
        )
        p.add_argument("--setup", default="A", help=f"cart setup ({', '.join(SETUP_NAMES)})")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--performer", choices=("expert", "novice"), default="expert")
        add_errors_option(p)

    snap = ssub.add_parser("snapshot", help="write left.png, right.png and truth.json for one moment")
    twin_options(snap)
    snap.add_argument("--out", type=Path, required=True, help="output folder")
    snap.add_argument(
        "--time", type=float, default=None, help="seconds into the demonstration (default: a third of it)"
    )
    snap.add_argument("--resolution", default="1920x1080", help="per eye, e.g. 1280x720")
    snap.set_defaults(func=run_snapshot)

    cal = ssub.add_parser("calibration-images", help="stereo checkerboard views for camera calibration")
    cal.add_argument("--out", type=Path, required=True, help="output folder (left_NN.png, right_NN.png, truth.json)")
    cal.add_argument("--views", type=int, default=20)
    cal.add_argument("--board", default="9x6", help="inner corners, columns x rows")
    cal.add_argument("--square", type=float, default=0.003, help="square size, metres")
    cal.add_argument("--resolution", default="1920x1080", help="per eye")
    cal.add_argument("--seed", type=int, default=0)
    cal.set_defaults(func=run_calibration_images)

    ros = parser.add_mutually_exclusive_group()
    ros.add_argument("--ros1", action="store_true", help="run the twin as a ROS 1 node (uses ROS_MASTER_URI)")
    ros.add_argument("--ros2", action="store_true", help="run the twin as a ROS 2 node (uses ROS_DOMAIN_ID)")
    twin_options(parser)
    parser.add_argument("--duration", type=float, help="seconds to publish (default: the whole demonstration)")
    parser.add_argument(
        "--resolution",
        help="per eye, for the published images (default 960x540 on ROS 1; 640x360 on ROS 2, whose Fast DDS "
        "drops larger images over UDP unless its socket buffers are raised: README)",
    )
    parser.add_argument(
        "--fps",
        type=float,
        default=15.0,
        help="image rate (the fast renderer keeps 960x540 at 30 Hz on 2 cores without a GPU: BENCHMARKS.md)",
    )
    parser.add_argument("--rig-name", default="jhu_daVinci", help="stereo rig name in the image topics")
    parser.add_argument("--no-video", action="store_true", help="publish the kinematics only")
    parser.add_argument(
        "--epoch-ns", type=int, help="ROS time (ns) at which the twin's script starts (default: 1.5 s from now)"
    )
    parser.add_argument("--video-only", action="store_true", help=argparse.SUPPRESS)
    parser.set_defaults(func=run_sim_node)

    err = ssub.add_parser("errors", help="reported-against-true PSM pose errors of the error model")
    twin_options(err)
    err.add_argument("--json", action="store_true")
    err.set_defaults(func=run_errors)


def _twin(args: argparse.Namespace, endoscope: EndoscopeConfig | None = None) -> DVRKTwin:
    return DVRKTwin(
        task=args.task,
        setup=args.setup,
        seed=args.seed,
        performer=NOVICE if args.performer == "novice" else EXPERT,
        endoscope=endoscope or EndoscopeConfig(),
        error_model=error_model(args),
    )


def run_snapshot(args: argparse.Namespace) -> int:
    from dvstear.sim.sources import SimVideoSource

    width, height = parse_resolution(args.resolution)
    twin = _twin(args, EndoscopeConfig(width=width, height=height))
    t_s = twin.run.duration_s / 3 if args.time is None else args.time
    if not 0.0 <= t_s <= twin.run.duration_s:
        raise UsageError(f"--time must be within the demonstration, 0 to {twin.run.duration_s:.1f} s")
    stamp = twin.epoch_ns + round(t_s * 1e9)
    video = SimVideoSource(twin)
    frame = video.frame_at(stamp)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, img in (("left.png", frame.left), ("right.png", frame.right)):
        if not cv2.imwrite(str(args.out / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise UsageError(f"cannot write {args.out / name}")
    from dvstear.sim.truth import snapshot_truth

    doc = snapshot_truth(twin, stamp, {"left": frame.left_camera, "right": frame.right_camera})
    (args.out / "truth.json").write_text(json.dumps(doc, indent=1))
    print(
        f"wrote {args.out / 'left.png'}, {args.out / 'right.png'} and {args.out / 'truth.json'} "
        f"({twin.task.name}, setup {twin.setup.name}, t = {t_s:.2f} s, {width}x{height} per eye)"
    )
    return 0


def run_calibration_images(args: argparse.Namespace) -> int:
    from dvstear.sim.calibration_views import BoardSpec, calibration_views
    from dvstear.sim.render import EndoscopeRenderer

    try:
        columns, rows = (int(v) for v in args.board.lower().split("x"))
    except ValueError:
        raise UsageError(f"--board must look like 9x6 (inner corners), got {args.board}") from None
    if args.views < 1 or args.square <= 0:
        raise UsageError("--views must be >= 1 and --square > 0")
    width, height = parse_resolution(args.resolution)
    twin = DVRKTwin(task="wire-chaser", setup="A", endoscope=EndoscopeConfig(width=width, height=height))
    board = BoardSpec(columns, rows, args.square)
    renderer = EndoscopeRenderer(twin)
    args.out.mkdir(parents=True, exist_ok=True)
    poses = []
    for view in calibration_views(renderer, board, args.views, seed=args.seed):
        for eye, img in (("left", view.left), ("right", view.right)):
            cv2.imwrite(str(args.out / f"{eye}_{view.index:02d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        poses.append(view.lc_T_board)
        print(f"\rview {view.index + 1}/{args.views}", end="", flush=True)
    print()
    renderer.release()
    from dvstear.sim.truth import calibration_truth

    doc = calibration_truth(twin.endoscope.stereo(), (columns, rows, args.square), poses)
    (args.out / "truth.json").write_text(json.dumps(doc, indent=1))
    print(
        f"wrote {len(poses)} stereo views of a {columns}x{rows} board ({args.square * 1e3:g} mm squares) to {args.out}"
    )
    return 0


def run_errors(args: argparse.Namespace) -> int:
    from dvstear.eval.realism import REAL_TRACKER_STUDY, tracker_study
    from dvstear.sim.stats import reported_pose_errors, rigid_fit_residual

    twin = _twin(args)
    rows = [reported_pose_errors(twin, arm) for arm in twin.psm_names]
    residual = {arm: rigid_fit_residual(twin, arm) for arm in twin.psm_names}
    study = {}
    for arm in twin.psm_names:
        if not args.json:
            print(f"{arm}: the tracker study (507 poses) and the pose model fitted in hindsight...", flush=True)
        study[arm] = tracker_study(twin, arm)
    if args.json:
        print_json(
            {
                "task": twin.task.name,
                "setup": twin.setup.name,
                "seed": twin.seed,
                "errors": twin.error_model.name,
                "error_model": twin.error_model.describe(),
                "arms": [asdict(r) for r in rows],
                # the tracker study's protocol (dvrk-errors.md): 507 poses over a workspace of its size
                "rigid_fit_residual_mm": {arm: s["rigid_fit_residual_mm"] for arm, s in study.items()},
                "family_fit_residual_mm": {arm: s["family_fit_residual_mm"] for arm, s in study.items()},
                "family_to_rigid_ratio": {arm: s["ratio"] for arm, s in study.items()},
                "tracker_study": study,
                # the same rigid fit over the task's own motion (the expert's run; an idle arm's fiducial tour)
                "run_rigid_fit_residual_mm": {arm: r.as_dict() for arm, r in residual.items()},
                "real_dvrk": REAL_TRACKER_STUDY,
                "real_dvrk_rigid_fit_residual_mm": REAL_RESIDUAL_MM,
            }
        )
        return 0
    print(
        f"reported vs true ecm_T_psm, {twin.task.name}, setup {twin.setup.name}, seed {twin.seed}, "
        f"error profile {twin.error_model.name}:"
    )
    header = ("arm", "L2 mm: mean +- std (min..max)", "|x|, |y|, |z| mm", "angle deg", "instrument part: mm (max), deg")
    print(f"{header[0]:6s} {header[1]:32s} {header[2]:18s} {header[3]:14s} {header[4]}")
    for r in rows:
        l2 = f"{r.l2_mm_mean:6.2f} +- {r.l2_mm_std:4.2f} ({r.l2_mm_min:5.2f}..{r.l2_mm_max:5.2f})"
        axes = ", ".join(f"{v:.1f}" for v in r.axis_mm_mean)
        angle = f"{r.angle_deg_mean:5.2f} +- {r.angle_deg_std:4.2f}"
        inst = f"{r.instrument_mm_mean:5.2f} ({r.instrument_mm_max:.2f}), {r.instrument_deg_mean:.2f}"
        print(f"{r.arm:6s} {l2:32s} {axes:18s} {angle:14s} {inst}")
    print("the tracker study's protocol (507 poses over 220 x 100 x 180 mm, the wrist over its range), mm:")
    for arm, st in study.items():
        r, f = st["rigid_fit_residual_mm"], st["family_fit_residual_mm"]
        print(
            f"  {arm:6s} after the best rigid fit: mean {r['mean']:.2f}, median {r['median']:.2f}, p95 {r['p95']:.2f}, "
            f"max {r['max']:.2f}; after the pose model in hindsight: mean {f['mean']:.2f} (ratio {st['ratio']:.2f})"
        )
    real = REAL_RESIDUAL_MM
    print(
        f"  a real Classic PSM, tracked optically: mean {real['mean']}, median {real['median']}, "
        f"p95 {real['p95']}, max {real['max']}; the pose model in hindsight 1.03 (ratio 0.47) "
        "(shared/reference/dvrk-errors.md)"
    )
    print("left after the best rigid fit over the task's own motion, mm:")
    for arm, res in residual.items():
        print(
            f"  {arm:6s} mean {res.mean:.2f}, median {res.median:.2f}, p95 {res.p95:.2f}, max {res.max:.2f} "
            f"over the {res.motion} ({res.samples} samples)"
        )
    offsets = twin.evaluation().suj_offsets
    print(
        "setup-joint potentiometer offsets: "
        + "; ".join(f"{k}: {np.array2string(np.round(v, 4))}" for k, v in offsets.items())
    )
    return 0


#: the tracker study of ``shared/reference/dvrk-errors.md`` (507 poses over 217 x 105 x 191 mm)
REAL_RESIDUAL_MM = {"mean": 2.18, "median": 2.12, "p95": 3.87, "max": 4.97}


def _die_with_parent() -> None:
    """In the video process, before it runs: SIGTERM when the node that started it dies, however it
    dies (killed, crashed). Otherwise an orphan would go on publishing another twin's images on the
    same topics, and a reader would pair them with the next node's. Linux only (prctl); elsewhere
    the node's own ``finally`` is all there is."""
    import contextlib
    import ctypes
    import signal

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG = 1


def run_sim_node(args: argparse.Namespace) -> int:
    from dvstear.cli.common import UsageError

    if not (args.ros1 or args.ros2):
        raise UsageError("give a subcommand (snapshot, calibration-images, errors), --ros1 or --ros2")
    import subprocess
    import sys
    import time

    from dvstear.backends import ros_client
    from dvstear.sim.ros_node import TwinRosNode

    flag = "--ros2" if args.ros2 else "--ros1"
    if args.resolution is None:
        args.resolution = "640x360" if args.ros2 else "960x540"
    w, h = parse_resolution(args.resolution)
    if args.video_only:
        client = ros_client("ros2" if args.ros2 else "ros1", node_name="dvstear_twin")
        twin = _twin(args, EndoscopeConfig(width=w, height=h))
        import os

        os.nice(5)  # on a busy CPU the 100 Hz kinematics process comes first, as on a robot
        node = TwinRosNode(
            twin, client, rig=args.rig_name, video_fps=args.fps, video=True, roles=("video", "camera_info")
        )
        node.run(args.duration, epoch_ns=args.epoch_ns, kinematics=False)
        return 0
    # Rendering holds the interpreter for tens of ms per frame: the images come from a second
    # process on the same twin epoch, so the 100 Hz kinematics never wait for them.
    epoch = args.epoch_ns if args.epoch_ns is not None else time.time_ns() + 1_500_000_000
    child = None
    if not args.no_video:
        cmd = [sys.executable, "-m", "dvstear.cli.main", "sim", flag, "--video-only", "--epoch-ns", str(epoch)]
        # the same twin as this process's: every twin option, the error profile included
        cmd += ["--task", args.task, "--setup", args.setup, "--seed", str(args.seed), "--performer", args.performer]
        cmd += ["--errors", args.errors]
        cmd += ["--resolution", args.resolution, "--fps", str(args.fps), "--rig-name", args.rig_name]
        if args.duration:
            cmd += ["--duration", str(args.duration)]
        child = subprocess.Popen(cmd, preexec_fn=_die_with_parent)
    # (the video process starts first: it comes up while this one does)
    client = ros_client("ros2" if args.ros2 else "ros1", node_name="dvstear_twin")
    twin = _twin(args, EndoscopeConfig(width=w, height=h))
    node = TwinRosNode(twin, client, rig=args.rig_name, video_fps=args.fps, video=False, roles=("robot", "button"))
    print(
        f"twin ({twin.task.name}, setup {twin.setup.name}) publishing the dVRK console's topics over "
        f"{client.label} at 100 Hz"
        + ("" if args.no_video else f" and /{args.rig_name}/{{left,right}}/image_raw at up to {args.fps:g} fps"),
        flush=True,
    )
    try:
        node.run(args.duration, epoch_ns=epoch)
    except KeyboardInterrupt:
        node.stop()
    finally:
        if child is not None:
            child.terminate()
            child.wait(timeout=10)
    print(f"published {node.published} arm samples", flush=True)
    return 0
