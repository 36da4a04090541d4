"""``dvstear calibrate ...`` and ``dvstear register``: calibration from files, with --json output."""

from __future__ import annotations

import argparse
import glob
from pathlib import Path

import cv2
import numpy as np

from dvstear.calibration.intrinsics import Board, BoardView, calibrate_mono, calibrate_stereo, detect_board
from dvstear.calibration.lab_files import API_COLUMNS, HAND_EYE_COLUMNS  # the parsers' help names them
from dvstear.cli.common import (
    UsageError,
    add_errors_option,
    add_source_options,
    error_model,
    other_robot_option,
    print_json,
    source_config,
)
from dvstear.errors import DvstearError


def board_options(p: argparse.ArgumentParser, live: bool = False) -> None:
    p.add_argument(
        "--board", required=True, help="checkerboard inner corners (9x6) or ChArUco squares (5x7), columns x rows"
    )
    p.add_argument("--square", type=float, required=True, help="square size, metres")
    p.add_argument("--charuco", action="store_true", help="the board is a ChArUco board")
    p.add_argument("--marker", type=float, default=0.0, help="ChArUco marker size, metres")
    p.add_argument("--dictionary", default="DICT_6X6_250", help="ChArUco dictionary")
    if not live:  # the live collection has its own --rig (required) and prints its verdict
        p.add_argument("--rig", type=Path, help="rig folder to write the result to")
        accept_option(p)
        p.add_argument("--json", action="store_true")


def accept_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--accept-implausible",
        action="store_true",
        help="write an estimate no dVRK could produce anyway (marked as such in the rig); without it such an "
        "estimate is refused with exit code 2",
    )


def add_parsers(sub: argparse._SubParsersAction) -> None:
    cal = sub.add_parser("calibrate", help="camera, stereo, hand-eye and API-correction calibration")
    csub = cal.add_subparsers(dest="cal_command", required=True, metavar="{camera,stereo,hand-eye,api,twin,collect}")

    cam = csub.add_parser("camera", help="intrinsics of one camera from board images")
    cam.add_argument("--images", required=True, help="glob of image files, e.g. 'left*.png'")
    cam.add_argument("--eye", choices=("left", "right"), default="left", help="which eye (for --rig)")
    board_options(cam)
    cam.set_defaults(func=run_camera)

    st = csub.add_parser("stereo", help="both cameras and their relative pose from paired board images")
    st.add_argument("--left", required=True, help="glob of left images")
    st.add_argument("--right", required=True, help="glob of right images (paired by sorted order)")
    board_options(st)
    st.set_defaults(func=run_stereo)

    he = csub.add_parser("hand-eye", help="hand-eye from robot and camera-to-target pose pairs (CSV)")
    he.add_argument("--pairs", type=Path, required=True, help="CSV with " + ",".join(HAND_EYE_COLUMNS))
    he.add_argument("--eye-to-hand", action="store_true", help="fixed camera, target on the hand: solve cart_T_c")
    he.add_argument("--threshold-mm", type=float, default=5.0)
    he.add_argument("--threshold-deg", type=float, default=1.5)
    he.add_argument("--rig", type=Path, help="rig folder to store the hand-eye in (eye in hand: the ECM's camera)")
    he.add_argument("--eye", choices=("left", "right"), default="left", help="which camera (for --rig)")
    accept_option(he)
    he.add_argument("--json", action="store_true")
    he.set_defaults(func=run_hand_eye)

    api = csub.add_parser("api", help="API error correction from reported and actual 3D points (CSV)")
    api.add_argument("--points", type=Path, required=True, help="CSV with " + ",".join(API_COLUMNS) + "[,set]")
    api.add_argument(
        "--threshold-mm",
        type=float,
        default=8.0,
        help="a point further than this from the others' rigid fit is set aside as a mistouch (default 8: "
        "more than a real PSM's non-rigid error leaves); one over 3 mm and 4x the others' is, too",
    )
    api.add_argument("--rig", type=Path, help="rig folder to store the correction in (with --psm and --eye)")
    api.add_argument("--psm", choices=("PSM1", "PSM2", "PSM3"), help="which PSM (for --rig)")
    api.add_argument("--eye", choices=("left", "right"), default="left", help="which camera's frame (for --rig)")
    accept_option(api)
    api.add_argument("--json", action="store_true")
    api.set_defaults(func=run_api)

    tw = csub.add_parser("twin", help="the whole calibration on the simulated twin (paper Tables II-IV)")
    tw.add_argument("--setup", default="A")
    tw.add_argument("--seed", type=int, default=0)
    tw.add_argument("--resolution", default="960x540", help="per eye")
    tw.add_argument("--rig", type=Path, help="rig folder to write every calibration to")
    add_errors_option(tw)
    tw.add_argument("--json", action="store_true")
    tw.set_defaults(func=run_twin)

    add_live_parsers(csub)

    reg = sub.add_parser("register", help="scene registration (Algorithm 1): c_T_s from images of the task")
    reg.add_argument("--task", required=True, help="task name or YAML file")
    reg.add_argument("--camera", type=Path, help="camera calibration (ROS or OpenCV YAML); live: default the rig's")
    reg.add_argument("--images", help="glob of frames (Algorithm 1 pools them); without it: live from --source")
    add_source_options(reg)
    reg.set_defaults(source=None)
    reg.add_argument("--rig", type=Path, help="live: rig folder with the cameras")
    reg.add_argument("--frames", type=int, default=10, help="live: frames to pool")
    reg.add_argument("--min-detections", type=int, default=10)
    reg.add_argument("--json", action="store_true")
    reg.set_defaults(func=run_register)


def _board(args: argparse.Namespace) -> Board:
    kind = "charuco" if args.charuco else "checkerboard"
    board = Board.parse(args.board, args.square, kind, args.marker, args.dictionary)
    if getattr(args, "rig", None):
        board.check_metric()  # what goes into the rig is in metres
    return board


def _paths(pattern: str) -> list[str]:
    paths = sorted(glob.glob(pattern))
    if not paths:
        raise UsageError(f"no files match {pattern!r}")
    return paths


def _views(paths: list[str], board: Board) -> tuple[list[BoardView], tuple[int, int], list[str]]:
    views, missing, size = [], [], None
    for i, p in enumerate(paths):
        gray = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise DvstearError(f"{p}: not an image OpenCV can read")
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif size != (gray.shape[1], gray.shape[0]):
            raise DvstearError(
                f"{p}: {gray.shape[1]}x{gray.shape[0]} differs from the first image ({size[0]}x{size[1]})"
            )
        view = detect_board(gray, board, name=f"{i:03d}:{Path(p).name}")
        if view is None:
            missing.append(p)
        else:
            views.append(view)
    assert size is not None
    return views, size, missing


def _intrinsics_doc(result, missing: list[str]) -> dict:  # type: ignore[no-untyped-def]
    cam = result.camera
    return {
        "rms_px": result.rms_px,
        "K": cam.K.tolist(),
        "dist": cam.D.tolist(),
        "image_size": [cam.width, cam.height],
        "per_view_rms_px": result.per_view_rms_px,
        "views_used": len(result.used),
        "rejected": result.rejected,
        "board_not_found": missing,
    }


def run_camera(args: argparse.Namespace) -> int:
    board = _board(args)
    paths = _paths(args.images)
    views, size, missing = _views(paths, board)
    result = calibrate_mono(views, size, name=args.eye)
    doc = _intrinsics_doc(result, missing)
    if args.rig:
        from dvstear.calibration.rig import Rig

        Rig(args.rig).save_camera(
            args.eye,
            result.camera,
            f"{len(views)} views of {args.images}",
            {"rms_px": result.rms_px},
            accept_implausible=args.accept_implausible,
        )
    if args.json:
        print_json(doc)
    else:
        print(
            f"{args.eye} camera from {len(views)} of {len(paths)} images: RMS reprojection error {result.rms_px:.4f} px"
        )
        print("K =\n" + np.array2string(result.camera.K, precision=3, suppress_small=True))
        print("dist = " + np.array2string(result.camera.D, precision=5))
        for name, why in result.rejected.items():
            print(f"  rejected {name}: {why}")
        for p in missing:
            print(f"  no board found in {p}")
    return 0


def run_stereo(args: argparse.Namespace) -> int:
    board = _board(args)
    left_paths, right_paths = _paths(args.left), _paths(args.right)
    if len(left_paths) != len(right_paths):
        raise UsageError(f"{len(left_paths)} left but {len(right_paths)} right images")
    lv, size, lm = _views(left_paths, board)
    rv, size_r, rm = _views(right_paths, board)
    if size != size_r:
        raise UsageError("left and right images differ in size")
    # pair by position in the sorted lists
    lv = [BoardView(v.name.split(":")[0], v.image_points, v.object_points) for v in lv]
    rv = [BoardView(v.name.split(":")[0], v.image_points, v.object_points) for v in rv]
    result = calibrate_stereo(lv, rv, size)
    doc = {
        "left": _intrinsics_doc(result.left, lm),
        "right": _intrinsics_doc(result.right, rm),
        "lc_T_rc": result.lc_T_rc.tolist(),
        "baseline": result.baseline_m,
        "stereo_rms_px": result.rms_px,
    }
    if args.rig:
        from dvstear.calibration import plausibility
        from dvstear.calibration.rig import Rig

        # what enters a dVRK's rig must be a dVRK's: judged before anything is written (the rig judges
        # every save too; here first, for the board's square size as the likely cause)
        accept = args.accept_implausible
        plausibility.refuse(plausibility.stereo(result.lc_T_rc, args.square), accept)
        for eye, r in (("left", result.left), ("right", result.right)):
            plausibility.refuse(plausibility.intrinsics(eye, r.camera.K, size, r.rms_px), accept)
        rig = Rig(args.rig)
        rig.save_camera("left", result.left.camera, args.left, {"rms_px": result.left.rms_px}, accept)
        rig.save_camera("right", result.right.camera, args.right, {"rms_px": result.right.rms_px}, accept)
        rig.save_stereo(result.lc_T_rc, f"{args.left} + {args.right}", {"rms_px": result.rms_px}, accept)
    if args.json:
        print_json(doc)
    else:
        print(
            f"left RMS {result.left.rms_px:.4f} px, right RMS {result.right.rms_px:.4f} px, "
            f"stereo RMS {result.rms_px:.4f} px"
        )
        print(
            f"baseline {result.baseline_m:.6g} (units of --square); lc_T_rc =\n"
            + np.array2string(result.lc_T_rc, precision=5, suppress_small=True)
        )
    return 0


def run_hand_eye(args: argparse.Namespace) -> int:
    from dvstear.calibration.lab_files import hand_eye_from_csv

    result, robot = hand_eye_from_csv(
        args.pairs,
        eye_to_hand=args.eye_to_hand,
        threshold_mm=args.threshold_mm,
        threshold_deg=args.threshold_deg,
        camera_at_the_scope_tip=bool(args.rig) and not args.eye_to_hand,
        accept_implausible=args.accept_implausible,
    )
    name = "cart_T_c" if args.eye_to_hand else "ecm_T_c"
    if args.rig:
        if args.eye_to_hand:
            raise UsageError("--rig stores the ECM's camera (eye in hand): not with --eye-to-hand")
        from dvstear.calibration.rig import Rig

        Rig(args.rig).save_hand_eye(
            args.eye,
            result.hand_T_cam,
            f"{args.pairs}: {len(result.inlier_poses)} of {len(robot)} poses",
            {"fit_rms_mm": result.rms_mm, "fit_rms_deg": result.rms_deg},
            accept_implausible=args.accept_implausible,
        )
    doc = {
        name: result.hand_T_cam.tolist(),
        "inliers": result.inlier_poses,
        "outliers": [i for i in range(len(robot)) if i not in result.inlier_poses],
        "residual_mm": {"rms": result.rms_mm, "per_motion": result.residual_mm.tolist()},
        "residual_deg": {"rms": result.rms_deg, "per_motion": result.residual_deg.tolist()},
        "motions": [list(m) for m in result.motions],
    }
    if args.json:
        print_json(doc)
    else:
        print(
            f"{name} from {len(result.inlier_poses)} of {len(robot)} poses (A X = X B residual RMS "
            f"{result.rms_mm:.3f} mm, {result.rms_deg:.3f} deg):"
        )
        print(np.array2string(result.hand_T_cam, precision=6, suppress_small=True))
    return 0


def run_api(args: argparse.Namespace) -> int:
    from dvstear.calibration.api_correction import api_correction
    from dvstear.calibration.lab_files import read_api_points

    data, rows = read_api_points(args.points)
    sets = [(r.get("set") or "fit").strip().lower() or "fit" for r in rows]
    from dvstear.validate import nearest

    for k, value in enumerate(sets):
        if value not in ("fit", "test"):
            guess = nearest(value, ("fit", "test"))
            raise DvstearError(
                f"{args.points}: row {k + 1}: set {value!r} is neither fit nor test"
                + (f" (did you mean {guess!r}?)" if guess else "")
            )
    fit = [i for i, s in enumerate(sets) if s == "fit"]
    test = [i for i, s in enumerate(sets) if s == "test"]
    result = api_correction(data[:, :3], data[:, 3:], fit, test, threshold_mm=args.threshold_mm)
    from dvstear.calibration import plausibility

    plausibility.refuse(
        plausibility.rigid_correction(result.c_T_ck, result.fit_residual_mm, result.heldout_residual_mm),
        args.accept_implausible,
    )
    if args.rig:
        if not args.psm:
            raise UsageError("--rig needs --psm (which PSM's correction this is)")
        from dvstear.calibration.rig import Rig

        errors: dict[str, float] = {"fit_mm": float(result.fit_residual_mm.mean())}
        if test:
            errors["heldout_mm"] = float(result.heldout_mean_mm)
        Rig(args.rig).save_api_correction(
            args.psm,
            args.eye,
            result.c_T_ck,
            f"{args.points}: {len(result.inliers)} of {len(fit)} points",
            errors,
            accept_implausible=args.accept_implausible,
        )
    doc = {
        "c_T_ck": result.c_T_ck.tolist(),
        "inliers": result.inliers,
        "fit_residual_mm": result.fit_residual_mm.tolist(),
        "heldout_residual_mm": result.heldout_residual_mm.tolist(),
        "uncorrected_heldout_mm": result.uncorrected_heldout_mm.tolist(),
    }
    if args.json:
        print_json(doc)
    else:
        print(
            f"c_T_ck from {len(result.inliers)} of {len(fit)} fitted points; fit residual mean "
            f"{result.fit_residual_mm.mean():.3f} mm"
        )
        if test:
            print(
                f"held-out points: {result.heldout_mean_mm:.3f} mm after correction "
                f"(before: {result.uncorrected_heldout_mm.mean():.3f} mm)"
            )
        print(np.array2string(result.c_T_ck, precision=6, suppress_small=True))
    return 0


def _register_live(args: argparse.Namespace, task):  # type: ignore[no-untyped-def]
    """Algorithm 1 on the next frames of a live source (left eye; both eyes are registered)."""
    from dvstear.backends import open_sources
    from dvstear.calibration.collect import register_now
    from dvstear.calibration.rig import Rig
    from dvstear.camera.io import read_camera

    if args.source is None:
        raise UsageError("give --images (files) or --source (live video)")
    stereo = None
    if args.rig:
        rig = Rig(args.rig)
        cams = (rig.camera("left"), rig.camera("right"))
        stereo = rig.stereo_or_none()
        task = rig.as_built(task)
    elif args.camera:
        cams = (read_camera(args.camera),) * 2
    else:
        cams = None
    kind, cfg = source_config(args, task=task)
    if cams is not None:
        cfg.resolution = cams[0].size  # the twin renders at the calibration's size
    with open_sources(kind, cfg) as sources:
        video = sources.require_video()
        cams = cams or video.cameras  # the camera_info topics (or the twin's), when no calibration is given
        left, _right, _ = register_now(
            video, task, cams, frames=args.frames, n_detect=args.min_detections, lc_T_rc=stereo
        )
    return left


def run_register(args: argparse.Namespace) -> int:
    from dvstear.camera.io import read_camera
    from dvstear.registration.aruco import MarkerDetector
    from dvstear.registration.scene import register_scene
    from dvstear.tasks.definition import load_task

    task = load_task(args.task)
    if args.images:
        if args.camera is None:
            raise UsageError("--images needs --camera")
        camera = read_camera(args.camera)
        detector = MarkerDetector(task.aruco_dictionary)
        detections = []
        for p in _paths(args.images):
            img = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise DvstearError(f"{p}: not an image OpenCV can read")
            detections.append(detector.detect(img))
        result = register_scene(detections, task, camera, n_detect=args.min_detections)
        from dvstear.calibration.plausibility import refuse_registration

        refuse_registration(result, task)
    else:
        result = _register_live(args, task)
    doc = {
        "c_T_s": result.c_T_s.tolist(),
        "rms_px": result.rms_px,
        "inliers": result.inliers,
        "correspondences": result.correspondences,
        "detections": result.n_detect,
        "frames": result.frames,
        "marker_ids": result.marker_ids,
        "per_frame_median_px": result.per_frame_median_px,
    }
    if args.json:
        print_json(doc)
    else:
        print(
            f"c_T_s from {result.frames} frames ({result.n_detect} marker detections, markers {result.marker_ids}), "
            f"{result.inliers}/{result.correspondences} inlier corners, RMS {result.rms_px:.3f} px:"
        )
        print(np.array2string(result.c_T_s, precision=6, suppress_small=True))
    return 0


def run_twin(args: argparse.Namespace) -> int:
    import sys

    from dvstear.calibration.rig import Rig
    from dvstear.eval.twin_calibration import calibrate_twin, report_dict
    from dvstear.sim.endoscope import parse_resolution

    def say(msg: str) -> None:
        sys.stderr.write(msg + "\n")

    report = calibrate_twin(
        args.setup,
        args.seed,
        parse_resolution(args.resolution),
        rig=Rig(args.rig) if args.rig else None,
        progress=say,
        error_model=error_model(args),
    )
    if args.json:
        print_json(report_dict(report))
    else:
        print(report.tables())
        if args.rig:
            print(f"calibrations written to {args.rig}/")
    return 0


# --- live collection from a robot (sim or ROS) ---------------------------------------------------


def add_live_parsers(sub: argparse._SubParsersAction) -> None:
    """``dvstear calibrate collect hand-eye`` and ``collect api``."""
    live = sub.add_parser(
        "collect",
        help="collect a calibration live from a robot (camera, hand-eye or API correction) into a rig",
        description="Hand-eye: move the ECM through still poses; each is registered from the video (both eyes with "
        "the rig's stereo calibration, else Algorithm 1 per eye) and paired with /ECM/measured_cp; the same views "
        "survey the task's markers as built (saved as survey_<task>.yaml, used by every later registration with "
        "the rig; --no-survey keeps the task file's). API correction: touch the task's fiducials with the jaw "
        "tip, a quick tap of the camera pedal per fiducial. Results are saved into the rig folder.",
    )
    lsub = live.add_subparsers(dest="collect_kind", required=True, metavar="{camera,hand-eye,api}")
    cam = lsub.add_parser("camera", help="both cameras' intrinsics and the stereo pose from board views, live")
    add_source_options(cam)
    board_options(cam, live=True)
    cam.add_argument("--rig", type=Path, required=True, help="rig folder to write both cameras and the stereo pose to")
    cam.add_argument("--views", type=int, default=20, help="board views to collect")
    cam.add_argument("--min-motion", type=float, default=30.0, help="px the board moves between kept views")
    cam.add_argument("--task", default="wire-chaser")
    cam.add_argument("--timeout", type=float, default=600.0, help="give up after this many seconds")
    accept_option(cam)
    other_robot_option(cam)
    cam.set_defaults(func=run_collect_camera)
    he = lsub.add_parser("hand-eye", help="hand-eye of both eyes from still ECM poses")
    api = lsub.add_parser("api", help="API correction of one PSM from fiducial touches")
    for p in (he, api):
        add_source_options(p)
        p.add_argument("--rig", type=Path, required=True, help="rig folder with the cameras (written back)")
        p.add_argument("--task", default="wire-chaser")
        p.add_argument("--timeout", type=float, default=600.0, help="give up after this many seconds")
        accept_option(p)
        other_robot_option(p)
    he.add_argument(
        "--poses", type=int, default=31, help="still ECM poses to fit (default 31; --test-poses more are visited)"
    )
    he.add_argument(
        "--test-poses",
        type=int,
        default=10,
        help="more poses, held out to report the error (default 10: 31 + 10 = 41 poses visited, as the paper)",
    )
    he.add_argument(
        "--no-survey", action="store_true", help="do not survey the markers (register against the task file)"
    )
    he.set_defaults(func=run_collect_hand_eye)
    api.add_argument("--fiducials", help="comma-separated fiducial names (default: all of the task's)")
    api.add_argument("--fit", type=int, default=8, help="touches used to fit; the rest are held out")
    api.set_defaults(func=run_collect_api)


def _live_sources(args: argparse.Namespace, twin_overrides: dict):  # type: ignore[no-untyped-def]
    from dvstear.backends import open_sources
    from dvstear.calibration.rig import Rig

    rig = Rig(args.rig)
    cams = (rig.camera("left"), rig.camera("right"))
    kind, cfg = source_config(args, task=args.task, twin_overrides=twin_overrides, resolution=cams[0].size)
    sources = open_sources(kind, cfg)
    try:  # the rig records the robot it is of; a rig of another robot is refused (--other-robot)
        rig.bind_robot(sources.robot.serials, None, args.other_robot)
    except BaseException:
        sources.stop()
        raise
    return rig, cams, sources


def run_collect_hand_eye(args: argparse.Namespace) -> int:
    from dvstear.calibration.collect import collect_hand_eye_samples
    from dvstear.calibration.workflow import hand_eye_from_samples

    n = args.poses + args.test_poses
    if args.poses < 3 or args.test_poses < 0:
        raise UsageError("--poses must be at least 3 and --test-poses not negative")
    overrides: dict = {}
    if args.source == "sim":
        from dvstear.sim.calibration_script import twin_ecm_tour

        overrides["ecm_moves"] = twin_ecm_tour(args.setup, args.seed, n)
    rig, cams, sources = _live_sources(args, overrides)
    print(
        f"move the ECM through {n} still poses with the task's markers in view ({args.poses} to fit, "
        f"{args.test_poses} held out to measure the error)",
        flush=True,
    )
    with sources:
        assert sources.task is not None
        until = sources.robot.clock.now_ns() + int(args.timeout * 1e9)
        samples = collect_hand_eye_samples(
            sources.robot,
            sources.require_video(),
            sources.task,
            cams,
            n,
            until_ns=until,
            progress=lambda i, k: print(f"  pose {i}/{k}", flush=True),
            lc_T_rc=rig.stereo_or_none(),
        )
    if len(samples) < args.poses:
        raise DvstearError(f"only {len(samples)} still ECM poses were registered (needed {args.poses})")
    out = hand_eye_from_samples(
        rig,
        samples,
        sources.task,
        args.poses,
        f"live collection ({args.source})",
        survey=not args.no_survey,
        accept_implausible=args.accept_implausible,
    )
    if out.survey is not None:
        sv = out.survey
        print(
            f"markers surveyed from {sv.views} views: corners {sv.rms_px:.2f} px rms "
            f"({sv.rms_px_file:.2f} px against the task file), up to {max(sv.moved_mm.values()):.2f} mm from the "
            f"file; saved {rig.path}/{rig.survey_file(sv.task_name)}"
        )
    for eye, res in out.fits.items():
        errors = res.errors()
        print(
            f"{eye}: ecm_T_c saved; "
            + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in errors.items())
        )
    print(f"verdict: {out.verdict.text()}")
    return 0


def run_collect_camera(args: argparse.Namespace) -> int:
    """Both cameras and the stereo pose from board views collected live (on the twin: a board held in view)."""
    import dataclasses

    from dvstear.backends import open_sources
    from dvstear.calibration.collect import BoardViewCollector
    from dvstear.calibration.rig import Rig
    from dvstear.calibration.workflow import intrinsics_from_views

    board = _board(args)
    kind, cfg = source_config(args, task=args.task)
    rig = Rig(args.rig)
    collector = BoardViewCollector(board, args.views, min_motion_px=args.min_motion)
    with open_sources(kind, cfg) as sources:
        rig.bind_robot(sources.robot.serials, None, args.other_robot)
        video = sources.require_video()
        if sources.twin is not None:
            from dvstear.sim.calibration_script import board_video

            video = board_video(
                sources.twin, sources.robot.clock, board.columns, board.rows, board.square_m, args.views, args.seed
            )
            sources = dataclasses.replace(sources, video=video)
            video.start()
        print(f"show the board to the endoscope: {args.views} views, still, all over the image", flush=True)
        deadline = video.clock.now_ns() + int(args.timeout * 1e9)
        try:
            while not collector.done and video.clock.now_ns() < deadline and not video.exhausted:
                frame = video.read(timeout_s=1.0)
                if frame is not None and collector.feed(frame) is not None:
                    print(
                        f"  view {len(collector.left)}/{args.views}, coverage {100 * collector.coverage:.0f} %",
                        flush=True,
                    )
        finally:
            if sources.twin is not None:
                video.stop()
    if collector.size is None:
        raise DvstearError("no video frame came from the source")
    out = intrinsics_from_views(
        rig,
        collector.left,
        collector.right,
        collector.size,
        f"live collection ({args.source})",
        collector.coverage,
        accept_implausible=args.accept_implausible,
    )
    st = out.stereo
    print(
        f"left RMS {st.left.rms_px:.4f} px, right RMS {st.right.rms_px:.4f} px, stereo RMS {st.rms_px:.4f} px, "
        f"baseline {st.baseline_m * 1e3:.3f} mm; written to {rig.path}/"
    )
    print(f"verdict: {out.verdict.text()}")
    return 0


def run_collect_api(args: argparse.Namespace) -> int:
    from dvstear.calibration.collect import collect_touches, register_now
    from dvstear.calibration.kinematic_correction import spread_order
    from dvstear.calibration.workflow import corrections_from_touches
    from dvstear.kinematics.correction import touch_rolls
    from dvstear.tasks.definition import load_task

    if not args.psm or len(args.psm) != 1:
        raise UsageError("give the one PSM that touches: --psm PSM1")
    psm = args.psm[0]
    task = load_task(args.task)
    names = args.fiducials.split(",") if args.fiducials else spread_order(task.fiducials)
    unknown = [n for n in names if n not in task.fiducials]
    if unknown:
        raise UsageError(f"the task has no fiducials {unknown} (it has {sorted(task.fiducials)})")
    if len(names) < args.fit + 2:
        raise UsageError(f"{len(names)} fiducials: need at least --fit + 2 = {args.fit + 2}")
    overrides: dict = {"script": ("touch", psm, tuple(names))} if args.source == "sim" else {}
    rig, cams, sources = _live_sources(args, overrides)
    task = rig.as_built(task)  # the markers and fiducials where the rig's survey found them
    with sources:
        rig.bind_robot(sources.robot.serials, {psm: sources.tools.get(psm, args.tool)}, args.other_robot)
        reg_l, reg_r, _ = register_now(sources.require_video(), task, cams, lc_T_rc=rig.stereo_or_none())
        print(f"touch {len(names)} fiducials with the {psm} jaw tip; a quick camera-pedal tap on each", flush=True)
        print(
            "  (turn the instrument's roll as asked for each touch, from your usual grip; vary its tilt a little: "
            "the pose correction learns what turns with the instrument from it)"
        )
        rolls = np.degrees(touch_rolls(len(names)))
        until = sources.robot.clock.now_ns() + int(args.timeout * 1e9)
        collector = collect_touches(
            sources.robot,
            psm,
            names,
            prompt=lambda name, i, k: print(f"  {i}/{k}: touch {name}, roll {rolls[i - 1]:+.0f} deg", flush=True),
            until_ns=until,
        )
        tool = sources.tools.get(psm, args.tool)
    out = corrections_from_touches(
        rig,
        psm,
        tool,
        collector.samples,
        collector.joint_stream,
        task,
        (reg_l, reg_r),
        args.fit,
        f"live touches ({args.source})",
        accept_implausible=args.accept_implausible,
    )
    for line in out.lines():
        print(line)
    print(
        f"saved every model, fitted on all {len(collector.samples)} touches, into {rig.path}; recordings of {psm} "
        f"use {out.model.description} (it held out best)"
    )
    print(f"verdict: {out.verdict.text()}")
    return 0
