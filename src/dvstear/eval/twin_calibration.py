"""The whole calibration, end to end on the twin: from rendered images and reported kinematics only.

1. Intrinsics of both eyes from rendered checkerboard views (paper Table II);
2. hand-eye of both eyes from ECM motions: 31 poses to fit, 10 to test (Table III);
3. API correction of PSM1 and PSM3 for both eyes: 8 touched fiducials to fit, 8 to test (Table IV).

The pipeline sees only what a real system sees (images, ``/ECM/measured_cp``, ``/PSMx/measured_cp``,
pedals); the twin's ground truth is used afterwards, to say how right each estimate is.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.backends import SourceConfig, open_sources
from dvstear.calibration.api_correction import ApiCorrectionResult
from dvstear.calibration.collect import (
    collect_hand_eye_samples,
    collect_touches,
    register_now,
    touches_from_samples,
)
from dvstear.calibration.handeye import HandEyeResult
from dvstear.calibration.intrinsics import (
    Board,
    BoardView,
    StereoResult,
    detect_board,
    tutorial_reprojection_error,
)
from dvstear.calibration.kinematic_correction import (
    API_TOUCHES,
    PoseCorrectionResult,
    spread_order,
)
from dvstear.calibration.rig import Rig
from dvstear.calibration.temporal import LatencyEstimate, estimate_video_latency, frame_registrations
from dvstear.calibration.workflow import corrections_from_touches, hand_eye_from_samples, intrinsics_from_views
from dvstear.camera.model import for_video
from dvstear.chain import p_ck_reported
from dvstear.geometry.transforms import transform_error, transform_points
from dvstear.kinematics.tools import jaw_tip_psm
from dvstear.sim.calibration_script import (
    ecm_tour,
    tour_end_s,
)
from dvstear.sim.calibration_views import BoardSpec, calibration_views
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.errors import ErrorModel
from dvstear.sim.render import EndoscopeRenderer
from dvstear.sim.twin import DVRKTwin, EcmMove

Array = NDArray[np.float64]

__all__ = [
    "TwinCalibrationReport",
    "calibrate_twin",
    "effective_hand_eye",
]


@dataclass
class TwinCalibrationReport:
    setup: str
    stereo: StereoResult
    intrinsics_vs_truth: dict[str, dict[str, float]]
    hand_eye: dict[str, HandEyeResult]
    hand_eye_heldout: dict[str, tuple[Array, Array]]  # eye -> (mm, deg) per held-out motion
    hand_eye_vs_truth: dict[str, tuple[float, float]]  # eye -> (mm, deg)
    api: dict[tuple[str, str], ApiCorrectionResult]  # (psm, eye): the paper's rigid c_T_ck
    api_vs_truth_mm: dict[tuple[str, str], float] = field(default_factory=dict)
    api_pose: dict[tuple[str, str], PoseCorrectionResult] = field(default_factory=dict)
    api_pose_vs_truth_mm: dict[tuple[str, str], float] = field(default_factory=dict)
    errors: str = "realistic"
    latency: LatencyEstimate | None = None
    true_latency_ms: float = 0.0
    #: the marker survey from the hand-eye views, against the task as the twin built it
    survey: dict[str, Any] | None = None
    #: the checkerboard's inner corners (each kept view has all of them; the twin's board is a
    #: checkerboard, whose ``columns x rows`` count corners)
    board_corners: int = 0

    def tables(self) -> str:
        L = []
        s = self.stereo
        L.append("Table II  camera calibration (reprojection error, px)")
        for eye, res in (("left", s.left), ("right", s.right)):
            views = list(res.per_view_rms_px.values())
            fx = self.intrinsics_vs_truth[eye]["fx_pct"]
            per_view = f"per view {np.mean(views):.3f} +- {np.std(views):.3f}"
            L.append(f"  {eye:5s} {res.rms_px:.3f}  ({per_view}); fx error vs truth {fx:.3f} %")
        L.append("Table III hand-eye on held-out motions (mm, deg)")
        for eye in ("left", "right"):
            mm, deg = self.hand_eye_heldout[eye]
            tm, td = self.hand_eye_vs_truth[eye]
            L.append(
                f"  {eye:5s} {mm.mean():.3f} +- {mm.std():.3f} mm, {deg.mean():.3f} +- {deg.std():.3f} deg "
                f"({len(self.hand_eye[eye].inlier_poses)} fit poses); ecm_T_c vs truth {tm:.3f} mm, {td:.3f} deg"
            )
        L.append("Table IV  API correction on 8 held-out points (mm): rigid (paper) | pose-dependent")
        allv, allp = [], []
        for (psm, eye), r in sorted(self.api.items()):
            allv += list(r.heldout_residual_mm)
            pr = self.api_pose.get((psm, eye))
            pose = ""
            if pr is not None:
                allp += list(pr.heldout_residual_mm)
                pose = (
                    f" | {pr.heldout_mean_mm:.3f} mm, vs truth "
                    f"{self.api_pose_vs_truth_mm.get((psm, eye), float('nan')):.3f} mm"
                )
            L.append(
                f"  {psm} {eye:5s} {r.heldout_mean_mm:.3f} mm (uncorrected {r.uncorrected_heldout_mm.mean():.1f} mm), "
                f"vs truth {self.api_vs_truth_mm.get((psm, eye), float('nan')):.3f} mm{pose}"
            )
        L.append(f"  rigid mean {np.mean(allv):.3f} +- {np.std(allv):.3f} mm   (paper: 0.55 +- 0.62 mm)")
        if allp:
            L.append(f"  pose  mean {np.mean(allp):.3f} +- {np.std(allp):.3f} mm")
        L.append(f"  (twin error profile: {self.errors}; touches made by the twin's operator, not placed on the truth)")
        if self.survey is not None:
            sv = self.survey
            L.append(
                f"Survey    {sv['views']} views: markers {sv['corner_error_mm']:.3f} mm from where they are "
                f"(the task file: {sv['file_error_mm']:.3f} mm); corners {sv['rms_px']:.2f} px rms "
                f"({sv['rms_px_file']:.2f} px with the file's layout)"
            )
        if self.latency is not None:
            la = self.latency
            L.append(
                f"Temporal  video latency {la.latency_ns * 1e-6:.1f} ms "
                f"(the twin's: {self.true_latency_ms:.1f} ms mean); "
                f"camera rotations agree to {la.rms_deg:.3f} deg rms ({la.rms_deg_at_zero:.3f} deg at 0 ms), "
                f"{la.frames} frames, {la.motion_deg:.0f} deg sweep"
            )
        return "\n".join(L)


def effective_hand_eye(twin: DVRKTwin, eye: str, stamps_ns: Sequence[int]) -> Array:
    """The hand-eye a perfect registration finds over the ECM poses at ``stamps_ns``: ``A X = X B``
    (:func:`~dvstear.calibration.handeye.hand_eye`) with the console's reported ECM poses and where
    the camera really was. What a hand-eye is judged by on the twin: the ECM's own kinematic error
    (an insertion offset, its pivot off the kinematics' RCM) moves the best hand-eye away from the
    camera's true mounting on the scope (``TwinTruth.ecm_T_lc``) by millimetres, and no registration
    can do better than this over those poses."""
    from dvstear.calibration.handeye import hand_eye

    truth = twin.evaluation()
    ecm = twin.reported_arms(np.asarray(stamps_ns, dtype=np.int64), np.arange(len(stamps_ns)))["ECM"]
    base_T_hand = np.stack([m.measured_cp for m in ecm])  # type: ignore[misc]
    cam = np.stack([(truth.lc_T_s if eye == "left" else truth.rc_T_s)(int(s)) for s in stamps_ns])
    return hand_eye(base_T_hand, cam).hand_T_cam


def calibrate_twin(
    setup: str = "A",
    seed: int = 0,
    resolution: tuple[int, int] = (960, 540),
    board_views: int = 20,
    n_fit: int = 31,
    n_test: int = 10,
    frames_per_pose: int = 3,
    rig: Rig | None = None,
    progress: Callable[[str], None] | None = None,
    error_model: ErrorModel | None = None,
) -> TwinCalibrationReport:
    if rig is None:  # the operator's workflow writes into a rig: a scratch one, thrown away after
        import tempfile

        with tempfile.TemporaryDirectory(prefix="dvstear-rig-") as scratch:
            return calibrate_twin(
                setup,
                seed,
                resolution,
                board_views,
                n_fit,
                n_test,
                frames_per_pose,
                Rig(scratch),
                progress,
                error_model,
            )
    say = progress or (lambda _msg: None)
    error_model = error_model or ErrorModel.profile("realistic")
    endoscope = EndoscopeConfig(width=resolution[0], height=resolution[1])
    truth_twin = DVRKTwin(task="wire-chaser", setup=setup, seed=seed, endoscope=endoscope, error_model=error_model)
    truth = truth_twin.evaluation()
    rig.bind_robot(  # the rig is of this robot (a rig of another is refused)
        truth_twin.serials, {p: truth_twin.cart.psm(p).tool.key for p in truth_twin.psm_names}
    )

    # 1. intrinsics (Table II)
    say(f"intrinsics: rendering {board_views} stereo checkerboard views")
    spec = BoardSpec(9, 6, 0.003)
    board = Board("checkerboard", 9, 6, spec.square_m)
    renderer = EndoscopeRenderer(truth_twin)
    left_views: list[BoardView] = []
    right_views: list[BoardView] = []
    import cv2

    for view in calibration_views(renderer, spec, board_views, seed=seed):
        for img, out in ((view.left, left_views), (view.right, right_views)):
            v = detect_board(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), board, name=f"{view.index:02d}")
            if v is not None:
                out.append(BoardView(v.name, v.image_points, v.object_points))
    renderer.release()
    # what an operator's session does with its board views (plausibility, the rig, the verdict)
    stereo = intrinsics_from_views(
        rig, left_views, right_views, resolution, f"twin setup {setup}: rendered views"
    ).stereo
    cams = (stereo.left.camera, stereo.right.camera)
    true_cams = (truth.stereo.left, truth.stereo.right)
    vs_truth = {
        eye: {"fx_pct": 100 * abs(c.fx - t.fx) / t.fx, "cx_px": abs(c.cx - t.cx), "cy_px": abs(c.cy - t.cy)}
        for eye, c, t in zip(("left", "right"), cams, true_cams, strict=True)
    }

    # 2. hand-eye (Table III)
    n_poses = n_fit + n_test
    say(f"hand-eye: moving the ECM through {n_poses} poses, registering the task at each")
    rng = np.random.default_rng([seed, 11])
    twin = DVRKTwin(
        task="wire-chaser",
        setup=setup,
        seed=seed,
        endoscope=endoscope,
        ecm_moves=ecm_tour(truth_twin, n_poses, rng, 1.0),
        error_model=error_model,
    )
    with open_sources("sim", SourceConfig(twin=twin)) as src:
        robot, video = src.robot, src.require_video()
        samples = collect_hand_eye_samples(
            robot,
            video,
            twin.task,
            cams,
            n_poses,
            frames_per_pose=frames_per_pose,
            until_ns=twin.epoch_ns + int(tour_end_s(n_poses) * 1e9),
            progress=lambda i, n: say(f"  pose {i}/{n}") if i % 10 == 0 else None,
            lc_T_rc=stereo.lc_T_rc,
        )
    if len(samples) < n_fit + 2:
        raise RuntimeError(f"only {len(samples)} ECM poses were registered")
    # 2a. the task's markers as built, surveyed from the fit poses' views, every view registered
    # again, and both eyes' hand-eye: what an operator's session does with its samples
    say(f"survey: the task's markers as built, from {n_fit} hand-eye views; the hand-eye")
    outcome = hand_eye_from_samples(rig, samples, twin.task, n_fit, f"twin setup {setup}")
    survey, built, samples = outcome.survey, outcome.built, outcome.samples
    assert survey is not None and built is not None  # the rig has the stereo pose (step 1)
    physical = twin.physical_task

    def _corner_mm(markers: Any) -> float:
        return float(
            np.mean(
                [np.linalg.norm(markers[m] - physical.markers[m].corners_s, axis=1).mean() for m in survey.observed]
            )
            * 1e3
        )

    survey_truth = {
        "views": survey.views,
        "rms_px": survey.rms_px,
        "rms_px_file": survey.rms_px_file,
        "corner_error_mm": _corner_mm(survey.markers),
        "file_error_mm": _corner_mm({m: twin.task.markers[m].corners_s for m in survey.observed}),
    }
    fit_s = samples[:n_fit]
    results, heldout, he_truth = {}, {}, {}
    for eye in ("left", "right"):
        # the truth a hand-eye is judged by: what a perfect registration gives over the same poses
        true_X = effective_hand_eye(twin, eye, [s.stamp_ns for s in fit_s])
        fitted = outcome.fits[eye]
        results[eye] = fitted.result
        heldout[eye] = (fitted.heldout_mm, fitted.heldout_deg)
        d, a = transform_error(fitted.hand_T_cam, true_X)
        he_truth[eye] = (float(d) * 1e3, float(np.degrees(a)))

    # 2b. temporal calibration: the endoscope swept with the markers in view
    say("temporal: sweeping the endoscope, registering every frame")
    latency = _temporal(setup, seed, endoscope, error_model, cams, results["left"].hand_T_cam, built)
    true_latency_ms = (error_model.video_latency_ns + 0.5 * error_model.video_jitter_ns) * 1e-6
    rig.save_video_latency(
        latency.latency_ns,
        f"twin setup {setup}: {latency.frames} frames over a {latency.motion_deg:.0f} deg endoscope sweep",
        {"rms_deg": latency.rms_deg, "rms_deg_without": latency.rms_deg_at_zero},
        search_ms=latency.search_ms,
    )

    # 3. API correction (Table IV): the paper's rigid c_T_ck and the pose-dependent correction
    api: dict[tuple[str, str], ApiCorrectionResult] = {}
    api_pose: dict[tuple[str, str], PoseCorrectionResult] = {}
    api_truth: dict[tuple[str, str], float] = {}
    api_pose_truth: dict[tuple[str, str], float] = {}
    # the fiducials spread over the task: the first 8 fit, the next 8 held out (the paper's Table IV);
    # the rig's corrections are fitted on all of them
    chosen = spread_order(truth_twin.task.fiducials)[:API_TOUCHES]
    for psm in ("PSM1", "PSM3"):
        say(f"API correction: {psm} touches {len(chosen)} fiducials")
        touch = DVRKTwin(
            task="wire-chaser",
            setup=setup,
            seed=seed,
            endoscope=endoscope,
            script=("touch", psm, tuple(chosen)),
            error_model=error_model,
        )
        with open_sources("sim", SourceConfig(twin=touch)) as src:
            reg_l, reg_r, _ = register_now(src.require_video(), built, cams, frames=10, lc_T_rc=stereo.lc_T_rc)
            collector = collect_touches(src.robot, psm, chosen, until_ns=touch.end_ns + 1_000_000_000)
            touch_samples = collector.samples
            tool = src.tools[psm]
        touches = touches_from_samples(touch_samples, built, collector.joint_stream)
        tip = jaw_tip_psm(tool)
        # what an operator's session does with its touches: the paper's 8 fit and 8 held out (Table IV),
        # every model refitted on all of them into the rig
        fit = corrections_from_touches(
            rig,
            psm,
            tool,
            touch_samples,
            collector.joint_stream,
            built,
            (reg_l, reg_r),
            8,
            f"twin setup {setup}: {len(touch_samples)} touches, tool {tool}",
            n_test=8,
        ).fit
        ev = touch.evaluation()
        # truth: the corrected held-out tips against where the tips really were
        true_tips = {
            eye: np.array(
                [(f(s.stamp_ns) @ ev.s_T_psm(psm, s.stamp_ns) @ np.append(tip, 1.0))[:3] for s in touch_samples]
            )
            for eye, f in (("left", ev.lc_T_s), ("right", ev.rc_T_s))
        }
        for eye in ("left", "right"):
            ecm_T_c = fit.ecm_T_c[eye]
            r, pr = fit.rigid[eye], fit.pose[eye]
            api[(psm, eye)], api_pose[(psm, eye)] = r, pr
            rep = p_ck_reported(ecm_T_c, touches.ecm_T_psm, tip)
            corrected = transform_points(r.c_T_ck, rep)
            api_truth[(psm, eye)] = float(np.linalg.norm(corrected[8:16] - true_tips[eye][8:16], axis=1).mean() * 1e3)
            leads = None
            if touches.joint_stream is not None and touches.stream_index is not None:
                leads = pr.joint.leads(touches.joint_stream)[touches.stream_index[8:16]]
            poses = pr.joint.ecm_T_psm_many(
                touches.ecm_T_psm[8:16], touches.joints[8:16], touches.cart_T_ecm[8:16], leads
            )
            rep_p = p_ck_reported(ecm_T_c, poses, tip)
            corr_p = transform_points(pr.c_T_ck, rep_p)
            api_pose_truth[(psm, eye)] = float(np.linalg.norm(corr_p - true_tips[eye][8:16], axis=1).mean() * 1e3)
    return TwinCalibrationReport(
        setup,
        stereo,
        vs_truth,
        results,
        heldout,
        he_truth,
        api,
        api_truth,
        api_pose,
        api_pose_truth,
        error_model.name,
        latency,
        true_latency_ms,
        survey_truth,
        board.columns * board.rows,
    )


def _temporal(
    setup: str,
    seed: int,
    endoscope: EndoscopeConfig,
    error_model: ErrorModel,
    cams: tuple,
    ecm_T_lc: Array,
    task: Any = None,
) -> LatencyEstimate:
    """Sweep the endoscope for 2 s (roll and yaw) and estimate the video's latency from the frames."""
    from dvstear.geometry.interpolation import PoseSeries
    from dvstear.registration.aruco import MarkerDetector
    from dvstear.sources.base import ArmState

    sweep = (EcmMove(1.0, 2.0, (0.06, -0.03, 0.0, 0.35)),)
    twin = DVRKTwin(
        task="wire-chaser", setup=setup, seed=seed, endoscope=endoscope, ecm_moves=sweep, error_model=error_model
    )
    detector = MarkerDetector(twin.task.aruco_dictionary)
    frames, stamps, poses = [], [], []
    with open_sources("sim", SourceConfig(twin=twin, video_fps=15.0)) as src:
        video = src.require_video()
        video.drop_until(twin.epoch_ns + 700_000_000)
        while (frame := video.read(timeout_s=1.0)) is not None and frame.stamp_ns < twin.epoch_ns + 3_300_000_000:
            frames.append(frame)
        while src.robot.clock.now_ns() < twin.epoch_ns + 3_500_000_000:
            for m in src.robot.read(timeout_s=0.5):
                if isinstance(m, ArmState) and m.arm == "ECM" and m.measured_cp is not None:
                    stamps.append(m.stamp_ns)
                    poses.append(m.measured_cp)
    st, c_T_s = frame_registrations(frames, task or twin.task, cams[0], detector)
    ecm = PoseSeries(np.asarray(stamps, dtype=np.int64), np.stack(poses))
    return estimate_video_latency(st, c_T_s, ecm, ecm_T_lc)


def report_dict(report: TwinCalibrationReport) -> dict[str, Any]:
    return {
        "setup": report.setup,
        "intrinsics": {
            eye: {
                "rms_px": r.rms_px,
                # the paper's Table II figure is this metric (RMS / sqrt(corners)), not an RMS
                "tutorial_error_px": (
                    tutorial_reprojection_error(list(r.per_view_rms_px.values()), report.board_corners)
                    if report.board_corners
                    else None
                ),
                "K": r.camera.K.tolist(),
                "dist": r.camera.D.tolist(),
                **report.intrinsics_vs_truth[eye],
            }
            for eye, r in (("left", report.stereo.left), ("right", report.stereo.right))
        },
        "baseline_m": report.stereo.baseline_m,
        "hand_eye": {
            eye: {
                "ecm_T_c": r.hand_T_cam.tolist(),
                "heldout_mm": report.hand_eye_heldout[eye][0].tolist(),
                "heldout_deg": report.hand_eye_heldout[eye][1].tolist(),
                "vs_truth_mm": report.hand_eye_vs_truth[eye][0],
                "vs_truth_deg": report.hand_eye_vs_truth[eye][1],
            }
            for eye, r in report.hand_eye.items()
        },
        "errors": report.errors,
        "api_correction": {
            f"{psm}/{eye}": {
                "c_T_ck": r.c_T_ck.tolist(),
                "heldout_mm": r.heldout_residual_mm.tolist(),
                # on the touches it was fitted to: what the paper's code reports as Table IV
                "fit_mm": r.fit_residual_mm.tolist(),
                "uncorrected_mm": r.uncorrected_heldout_mm.tolist(),
                "vs_truth_mm": report.api_vs_truth_mm[(psm, eye)],
                **(
                    {
                        "pose_heldout_mm": report.api_pose[(psm, eye)].heldout_residual_mm.tolist(),
                        "pose_vs_truth_mm": report.api_pose_vs_truth_mm[(psm, eye)],
                        "pose_joint": report.api_pose[(psm, eye)].joint.to_dict(),
                    }
                    if (psm, eye) in report.api_pose
                    else {}
                ),
            }
            for (psm, eye), r in report.api.items()
        },
        "survey": report.survey,
    }


def twin_session_api_correction(
    rig: Rig,
    twin: DVRKTwin,
    psms: tuple[str, ...] = ("PSM1", "PSM3"),
    n_fit: int = 8,
    n_touch: int = API_TOUCHES,
    progress: Callable[[str], None] | None = None,
) -> dict[str, str]:
    """The API correction of ``twin``'s session (its setup and seed: its setup joints' errors) made
    as an operator makes it, written into ``rig`` (a copy, usually): the task registered with the
    rig's cameras, ``n_touch`` fiducials touched by the twin's operator per PSM, the first ``n_fit``
    fitted (:func:`~dvstear.calibration.workflow.corrections_from_touches`). A correction holds
    for the setup joints it was made at; live kinematics on another session need their own.
    Returns the model each PSM's recordings would use."""
    import dataclasses as _dc

    from dvstear.calibration.kinematic_correction import spread_order
    from dvstear.calibration.workflow import corrections_from_touches

    say = progress or (lambda _m: None)
    task = rig.as_built(twin.task)
    cams = (rig.camera("left"), rig.camera("right"))
    names = tuple(spread_order(task.fiducials)[:n_touch])
    models = {}
    for psm in psms:
        say(f"the session's API correction: {psm} touches {len(names)} fiducials")
        touch = DVRKTwin(
            task=twin.task,
            setup=twin.setup,
            seed=twin.seed,
            performer=twin.performer,
            error_model=twin.error_model,
            endoscope=_dc.replace(twin.endoscope),
            script=("touch", psm, names),
            robot_seed=twin.robot_seed,
        )
        with open_sources("sim", SourceConfig(twin=touch)) as src:
            video = src.require_video()
            live = video.cameras
            use = for_video(cams, live[0].size)
            reg_l, reg_r, _ = register_now(video, task, use, frames=10, lc_T_rc=rig.stereo_or_none())
            collector = collect_touches(src.robot, psm, names, until_ns=touch.end_ns + 1_000_000_000)
            tool = src.tools[psm]
        out = corrections_from_touches(
            rig, psm, tool, collector.samples, collector.joint_stream, task, (reg_l, reg_r), n_fit, "the twin's session"
        )
        models[psm] = str(out.model)
    return models
