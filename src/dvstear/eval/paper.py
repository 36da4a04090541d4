"""``dvstear eval paper``: every measurement of the paper, reproduced on the twin with its protocol.

Table I   pose estimation: an ArUco marker on a block in each PSM's jaws, its pose from the
          pipeline (eq. 1 and the registration) against its pose by PnP in the rendered left
          image, N = 26 poses per PSM over the expert's recording (and, beside it, the recorded
          tool against where it really was);
Table II  camera calibration from 40 checkerboard views;
Table III hand-eye, 31 ECM motions to fit, 10 to test;
Table IV  API correction, 8 touches to fit, 8 to test;
Table V   scene registration against a simulated optical tracker: the task carried by hand to
          N = 29 poses in front of the still endoscope (turns and shifts as in the paper's own
          tracker data), each registered on one eye, its motion from the first pose against the
          tracker's;
then the ghosts (eq. 3) over setups B and C with the endoscope moving, for the paper's rigid
correction and the pose-dependent one, and the temporal calibration.

Everything is estimated from rendered images and reported kinematics; the twin's truth is only
the reference the estimates are compared with, through the paper's own references: Table I's
visual baseline (a small marker's PnP, the block a little off its CAD pose in the jaws), Table V's
optical tracker (its noise, an NDI Polaris' specification, and its rigid body's mount off the CAD by
as much as the paper's was: 22.8 mm and 3.4 deg, measured on the paper's own tracker data).
The paper's figures sit beside the twin's.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.calibration.correction_model import CorrectionModel
from dvstear.calibration.rig import Rig
from dvstear.errors import DvstearError
from dvstear.eval.ghost_eval import GhostEvalConfig, eval_ghost, expert_twin
from dvstear.eval.twin_calibration import calibrate_twin, report_dict
from dvstear.geometry.transforms import invert, rotation_angle_between
from dvstear.parallel import ExecutorConfig, Job, run_jobs
from dvstear.playback.trajectory import GhostTrajectory, calibration_from_rig
from dvstear.recording.reader import read_recording
from dvstear.registration.scene import N_FRAME
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.errors import ErrorModel
from dvstear.sim.twin import DVRKTwin

Array = NDArray[np.float64]

__all__ = [
    "PAPER",
    "PaperConfig",
    "run_paper",
    "table_i",
    "table_v",
]

#: the paper's figures (mean, std), Tables I-V and the headline
PAPER: dict[str, Any] = {
    "table_i": {
        "PSM1": {"x": (1.33, 0.93), "y": (1.79, 1.57), "z": (1.52, 1.24), "l2": (3.06, 1.65), "angle": (6.53, 5.71)},
        "PSM3": {"x": (1.04, 0.85), "y": (2.97, 1.70), "z": (2.96, 1.93), "l2": (4.66, 2.04), "angle": (3.44, 2.30)},
        "combined_l2": (3.86, 2.01),
    },
    "table_ii": {"left": (0.027, 0.003), "right": (0.032, 0.004)},
    "table_iii": {
        "left": {"l2": (11.95, 5.58), "angle": (2.75, 1.37)},
        "right": {"l2": (6.78, 3.69), "angle": (1.83, 0.87)},
    },
    "table_iv": {
        "PSM1": {"left": (0.15, 0.08), "right": (0.21, 0.10)},
        "PSM3": {"left": (0.92, 0.71), "right": (0.92, 0.73)},
    },
    "table_v": {
        "left": {"x": (4.34, 3.51), "y": (0.99, 0.95), "z": (3.73, 3.08), "l2": (6.56, 3.61), "angle": (2.84, 1.80)},
        "right": {"x": (4.39, 3.62), "y": (1.07, 1.05), "z": (7.96, 4.65), "l2": (9.94, 4.50), "angle": (7.40, 2.53)},
    },
}

#: a simulated NDI Polaris: position and orientation noise of its rigid body (RMS; 0.25 mm is the
#: Polaris' position specification, the orientation of a ~50 mm marker tool UNVERIFIED)
TRACKER_NOISE_M = 0.00025
TRACKER_NOISE_RAD = np.deg2rad(0.25)
#: the rigid body's mount on the registration target (the paper: ``track_T_s`` "known from the CAD
#: model"): where the CAD puts the target's origin in the tracker's frame, and how far the target's
#: frame really is from it. Measured on the paper's own tracker data (the authors' ExpertPlaybackApp,
#: ``resources/validation/camToScene/DecData``, 4 sets of 28 trials, left and right, one- and
#: ten-frame registrations): the ``track_T_s`` that best explains the tracker's motions against the
#: registrations' is 21-24 mm (mean 22.8) and 2.9-4.4 deg (mean 3.4) off the CAD's in every set
#: (``benchmarks/bench_paper_raw_data.py``): the CAD's mount and the marker map together, as the
#: paper's comparison sees them. The twin's mount is off by those magnitudes in a direction drawn
#: per session.
TRACKER_MOUNT_M = (0.08, 0.0, -0.03)
TRACKER_MOUNT_ERROR_M, TRACKER_MOUNT_ERROR_RAD = 0.0228, np.deg2rad(3.4)
#: the paper's Table V motions, measured on the same data (the ten-frame sets, left and right):
#: the target turned by 13.6 / 15.6 deg on average from its base pose (at most 37.8 / 36.0) and
#: shifted by 46.2 / 47.1 mm (at most 78.1 / 79.6), 351 / 365 mm from the endoscope
TABLE_V_TURN_MEAN_DEG, TABLE_V_TURN_MAX_DEG = 14.6, 38.0
TABLE_V_SHIFT_MEAN_M, TABLE_V_SHIFT_MAX_M, TABLE_V_PAPER_DISTANCE_M = 0.0466, 0.0796, 0.358

log = logging.getLogger(__name__)

#: the correction models every table is made with
MODELS = tuple(str(m) for m in CorrectionModel)


@dataclass(frozen=True)
class PaperConfig:
    out: Path
    setup: str = "A"
    seed: int = 0
    errors: str = "realistic"
    quick: bool = False
    ghost_setups: tuple[str, ...] = ("B", "C")
    #: ``rigid``: the paper's method alone (its rigid correction, its one-eye registration in the
    #: playback); None: both corrections, the stereo registration
    correction: str | None = None


def _ms(values: Any) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    return (
        {"mean": float(v.mean()), "std": float(v.std()), "n": int(v.size)}
        if v.size
        else {"mean": float("nan"), "std": float("nan"), "n": 0}
    )


#: Table I's object in the jaws: the side of its ArUco marker, and how far the object as grasped
#: sits from where its CAD says (per axis, RMS). UNVERIFIED: the paper gives neither (the Stable
#: Grasp object of Avinash et al. 2019 carries a marker of about a centimetre).
HELD_MARKER_M = 0.010
GRASP_ERROR_M, GRASP_ERROR_RAD = 0.0005, np.deg2rad(2.0)
#: an id no task uses (the twin's tasks number theirs from 0)
HELD_MARKER_ID = 49


def held_marker_pose(side: Array) -> Array:
    """``psm_T_ar``: the marker on a block held by its edge in the jaws, 9 mm to ``side`` (a unit
    axis of the tool frame across the jaws) of the tool's axis, its face tilted 45 degrees from
    the jaws' direction back towards the shaft, so the endoscope sees it past the instrument."""
    a = np.asarray(side, dtype=np.float64)
    n = (a - np.array([0.0, 0.0, 1.0])) / np.sqrt(2.0)
    x = np.cross(np.array([0.0, 0.0, 1.0]), a)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(n, x), n])
    T[:3, 3] = 0.009 * a + 0.004 * np.array([0.0, 0.0, 1.0])
    return T


def _facing_side(truth: Any, psm: str, stamps: Any) -> Array:
    """The side of the jaws to hold the block on that faces the left camera most of the time (the
    lab mounts the object so that the camera sees its marker)."""
    sides = [np.array(a, dtype=np.float64) for a in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0))]
    score = np.zeros(len(sides))
    for s in stamps:
        c_T_psm = truth.lc_T_s(int(s)) @ truth.s_T_psm(psm, int(s))
        to_cam = -c_T_psm[:3, 3] / np.linalg.norm(c_T_psm[:3, 3])
        score += [float((c_T_psm[:3, :3] @ held_marker_pose(a)[:3, 2]) @ to_cam) for a in sides]
    return sides[int(np.argmax(score))]


def _grasp_error(rng: np.random.Generator) -> Array:
    from scipy.spatial.transform import Rotation

    E = np.eye(4)
    E[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, GRASP_ERROR_RAD, 3)).as_matrix()
    E[:3, 3] = rng.normal(0.0, GRASP_ERROR_M, 3)
    return E


def _marker_pnp(camera: Any, corners_px: Array, side_m: float) -> Array | None:
    """``c_T_ar`` from a marker's four corners: OpenCV's IPPE for a square (the paper: MAGSAC PnP)."""
    import cv2

    h = side_m / 2.0
    obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    ok, rvec, tvec = cv2.solvePnP(obj, corners_px.reshape(4, 1, 2), camera.K, camera.D, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        return None
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return T


def table_i(
    rig: Rig, recording: str | Path, n: int = 26, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """The paper's protocol for Table I, for both corrections.

    Each PSM holds a block with an ArUco marker (as grasped: a little off its CAD pose); at ``n``
    moments spread over the expert's recording where the left camera sees the marker, the marker's
    pose from the pipeline, ``lc_T_s(t) @ s_T_psm(t) @ psm_T_ar`` (the registration carried by the
    reported ECM motion, the recorded tool, the block's CAD pose), is compared with its pose by PnP
    on its four corners in the rendered left image, solved with the rig's left intrinsics (the
    paper's baseline, with its own error). ``truth_l2``/``truth_angle``: the recorded tool against
    where it really was (the twin's truth, in the left camera), for comparison.
    """
    from dvstear.chain import TaskCalibration
    from dvstear.geometry.interpolation import PoseSeries
    from dvstear.registration.aruco import MarkerDetector
    from dvstear.sim.render import EndoscopeRenderer

    say = progress or (lambda _m: None)
    rec = read_recording(recording)
    expert = expert_twin(rec)
    truth = expert.evaluation()
    camera = rig.camera("left")
    ecm = PoseSeries(rec.stamps["/ECM/measured_cp"], rec.poses["/ECM/measured_cp"])
    dictionary = expert.task.aruco_dictionary_object()
    detector = MarkerDetector(dictionary)
    cals: dict[str, TaskCalibration] = {m: calibration_from_rig(rec, rig, m) for m in MODELS}
    trajs = {m: GhostTrajectory.from_recording(rec, calibration=c) for m, c in cals.items()}
    psms = trajs["rigid"].psms
    renderer = EndoscopeRenderer(expert)
    grasp_rng = np.random.default_rng([expert.seed, 43])
    rows: dict[str, dict[str, list[Any]]] = {}
    try:
        for psm in psms:
            stamps = trajs["rigid"].tracks[psm].poses.stamps_ns
            probe = stamps[np.linspace(0, len(stamps) - 1, 4 * n).round().astype(int)]
            psm_T_ar = held_marker_pose(_facing_side(truth, psm, probe[::8]))
            held = renderer.hold_marker(
                psm, dictionary, HELD_MARKER_ID, HELD_MARKER_M, psm_T_ar @ _grasp_error(grasp_rng)
            )
            got: dict[str, list[Any]] = {"stamps": [], "truth": [], **{m: [] for m in MODELS}}
            order = np.argsort(np.arange(len(probe)) % 4, kind="stable")  # every 4th first: spread over the run
            for i in order:
                if len(got["stamps"]) >= n:
                    break
                s = int(probe[i])
                if not all(trajs[m].valid(psm, s) for m in trajs):
                    continue
                left, _ = renderer.render(s, frame_index=int(i))
                seen = detector.detect(left).as_dict().get(HELD_MARKER_ID)
                if seen is None:
                    continue
                c_T_ar = _marker_pnp(camera, seen, HELD_MARKER_M)
                if c_T_ar is None:
                    continue
                cart_T_ecm = ecm.at(np.array([s]), extrapolate="clamp")[0]
                got["stamps"].append(s)
                recorded = {m: trajs[m].s_T_psm(psm, s) for m in trajs}
                for m in MODELS:
                    got[m].append((cals[m].lc_T_s(cart_T_ecm) @ recorded[m] @ psm_T_ar, c_T_ar))  # type: ignore[operator]
                got["truth"].append(
                    (truth.lc_T_s(s) @ recorded["rigid"], truth.lc_T_s(s) @ truth.s_T_psm(psm, s))  # type: ignore[operator]
                )
            renderer.let_go(held)
            say(f"  table I: {psm}, the marker seen at {len(got['stamps'])} of {len(probe)} moments")
            rows[psm] = got
    finally:
        renderer.release()

    def stats(pairs: list[tuple[Array, Array]]) -> dict[str, Any]:
        if not pairs:
            nan = _ms([])
            return {"x": nan, "y": nan, "z": nan, "l2": nan, "angle": nan}
        d = np.array([np.abs(a[:3, 3] - b[:3, 3]) * 1e3 for a, b in pairs])
        ang = [float(np.degrees(rotation_angle_between(a[:3, :3], b[:3, :3]))) for a, b in pairs]
        return {
            "x": _ms(d[:, 0]),
            "y": _ms(d[:, 1]),
            "z": _ms(d[:, 2]),
            "l2": _ms(np.linalg.norm(d, axis=1)),
            "angle": _ms(ang),
        }

    out: dict[str, Any] = {}
    for m in MODELS:
        doc: dict[str, Any] = {}
        for psm in psms:
            doc[psm] = stats(rows[psm][m])
            if m == "rigid":
                t = stats(rows[psm]["truth"])
                doc[psm].update({"truth_l2": t["l2"], "truth_angle": t["angle"]})
            doc[psm]["n"] = len(rows[psm]["stamps"])
        doc["combined_l2"] = _ms([doc[p]["l2"]["mean"] for p in psms])
        out[m] = doc
    out["protocol"] = {
        "marker_m": HELD_MARKER_M,
        "grasp_error_m": GRASP_ERROR_M,
        "grasp_error_deg": float(np.degrees(GRASP_ERROR_RAD)),
        "baseline": "PnP (IPPE, square) of the held marker's corners in the rendered left image, rig's left intrinsics",
    }
    return out


def _sized(rng: np.random.Generator, mean: float, top: float) -> float:
    """A size in [0, ``top``] with mean ``mean``: ``top * u ** (1 / k)``, ``u`` uniform, whose mean
    is ``top * k / (k + 1)`` (``k = mean / (top - mean)``: k < 1 favours small sizes, k > 1 large
    ones). The paper's turns (k 0.62) and shifts (k 1.41) are of both kinds."""
    k = mean / (top - mean)
    return float(top * rng.uniform() ** (1.0 / k))


def _random_pose(rng: np.random.Generator, angle_rad: float, shift_m: float) -> Array:
    """A turn of ``angle_rad`` about an axis and a shift of ``shift_m`` in a direction, both uniform
    on the sphere."""
    from scipy.spatial.transform import Rotation

    axis, direction = rng.normal(size=3), rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(angle_rad * axis / np.linalg.norm(axis)).as_matrix()
    T[:3, 3] = shift_m * direction / np.linalg.norm(direction)
    return T


def table_v_motions(rng: np.random.Generator, n: int, distance_m: float) -> list[Array]:
    """The paper's Table V protocol: the target carried by hand in front of a still endoscope to
    ``n - 1`` poses after its base pose (``s0_T_sk``, the first the identity).

    The sizes match the motions in the paper's own tracker data (``resources/validation/camToScene/
    DecData`` of the authors' ExpertPlaybackApp, the ten-frame sets, 28 trials per eye, measured by
    ``benchmarks/bench_paper_raw_data.py``) in their mean and their largest: a turn about an axis in
    any direction, its angle with the paper's mean (:data:`TABLE_V_TURN_MEAN_DEG`) and never over
    its largest (:data:`TABLE_V_TURN_MAX_DEG`; :func:`_sized`), and a shift in any direction
    likewise (:data:`TABLE_V_SHIFT_MEAN_M`, :data:`TABLE_V_SHIFT_MAX_M` at the paper's
    :data:`TABLE_V_PAPER_DISTANCE_M`), scaled to this view's ``distance_m`` so the target moves as
    far across the image as the paper's did.
    """
    scale = distance_m / TABLE_V_PAPER_DISTANCE_M
    out = [np.eye(4)]
    for _ in range(n - 1):
        angle = np.radians(_sized(rng, TABLE_V_TURN_MEAN_DEG, TABLE_V_TURN_MAX_DEG))
        shift = _sized(rng, TABLE_V_SHIFT_MEAN_M * scale, TABLE_V_SHIFT_MAX_M * scale)
        out.append(_random_pose(rng, float(angle), shift))
    return out


def _motion_stats(motions: Sequence[Array]) -> dict[str, Any]:
    """The sizes of the motions from the base pose: turn (deg) and shift (mm)."""
    turn = [float(np.degrees(rotation_angle_between(np.eye(3), m[:3, :3]))) for m in motions]
    shift = [float(np.linalg.norm(m[:3, 3]) * 1e3) for m in motions]
    return {"turn_deg": _ms(turn), "shift_mm": _ms(shift)}


def tracker_readings(
    lc_T_s: Sequence[Array],
    s_T_track: Array,
    track_T_s_cad: Array,
    rng: np.random.Generator | None = None,
    noise_m: float = TRACKER_NOISE_M,
    noise_rad: float = TRACKER_NOISE_RAD,
) -> list[Array]:
    """What the paper's comparison takes from the tracker at each pose of the target: the rigid
    body's pose (``NDI_T_track``, its noise RMS in position and orientation when ``rng`` is given),
    then the CAD's ``track_T_s``. The tracker's frame is the left camera's (both still: a motion
    relative to the base pose does not see it)."""
    from scipy.spatial.transform import Rotation

    out = []
    for T in lc_T_s:
        nd_T_track = T @ s_T_track
        if rng is not None:
            nd_T_track[:3, 3] += rng.normal(0.0, noise_m / np.sqrt(3), 3)
            nd_T_track[:3, :3] = (
                Rotation.from_rotvec(rng.normal(0.0, noise_rad / np.sqrt(3), 3)).as_matrix() @ nd_T_track[:3, :3]
            )
        out.append(nd_T_track @ track_T_s_cad)
    return out


def table_v_trials(seen: Sequence[Array], reference: Sequence[Array]) -> tuple[Array, Array, Array]:
    """The paper's Table V metric per pose after the first: each pose's motion from the first
    (``inv(T_0) @ T_k``) as registered against as the reference saw it. Returns |x|, |y|, |z| of
    the translation's difference (mm, the target's frame; shape (n - 1, 3)), its L2 and the angle
    between the rotations (deg)."""
    axes, ang = [], []
    for k in range(1, len(seen)):
        a = invert(seen[0]) @ seen[k]
        b = invert(reference[0]) @ reference[k]
        axes.append(np.abs(a[:3, 3] - b[:3, 3]) * 1e3)
        ang.append(float(np.degrees(rotation_angle_between(a[:3, :3], b[:3, :3]))))
    ax = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    return ax, np.linalg.norm(ax, axis=1), np.asarray(ang, dtype=np.float64)


def table_v_errors(seen: Sequence[Array], reference: Sequence[Array]) -> dict[str, Any]:
    """:func:`table_v_trials`' figures as the table gives them (mean, std, n)."""
    ax, l2, ang = table_v_trials(seen, reference)
    return {"x": _ms(ax[:, 0]), "y": _ms(ax[:, 1]), "z": _ms(ax[:, 2]), "l2": _ms(l2), "angle": _ms(ang)}


#: fewer compared poses than this for an eye and Table V is not reported (a protocol of 29)
TABLE_V_MIN_POSES = 5


def table_v(
    rig: Rig,
    setup: str,
    seed: int,
    errors: str,
    resolution: tuple[int, int],
    n: int = 29,
    frames_per_pose: int = N_FRAME,
    mount_error: bool = True,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Scene registration against a simulated optical tracker, as the paper's Table V: the task
    carried to ``n`` poses in front of the still endoscope (:func:`table_v_motions`), each pose
    registered by Algorithm 1 on each eye alone (the rig's intrinsics, ``frames_per_pose`` frames,
    the paper's ten by default), its motion from the first pose against the tracker's.

    ``mount_error`` False: the tracker's rigid body exactly where the CAD says (the registration's
    share alone). Each eye also gets ``registration_alone``: its motions against the true ones.
    A pose an eye does not register is left out of that eye's figures (``compared`` says how many
    were kept, ``motions`` their sizes).
    """
    from dvstear.camera.model import for_video
    from dvstear.registration.aruco import MarkerDetector, RegistrationError
    from dvstear.registration.scene import N_DETECT, register_scene
    from dvstear.sim.render import EndoscopeRenderer

    twin = DVRKTwin(
        task="wire-chaser",
        setup=setup,
        seed=seed,
        endoscope=EndoscopeConfig(width=resolution[0], height=resolution[1]),
        error_model=ErrorModel.profile(errors),
    )
    truth = twin.evaluation()
    lc_T_s0 = truth.lc_T_s(twin.epoch_ns)
    distance_m = float(np.linalg.norm(lc_T_s0[:3, 3]))
    motions = table_v_motions(np.random.default_rng([seed, 37]), n, distance_m)
    noise = np.random.default_rng([seed, 41])
    # the tracker's rigid body on the target, where the CAD says (track_T_s) and where it is: off
    # by the paper's measured mount error, in a direction of this session's draw
    track_T_s_cad = np.eye(4)
    track_T_s_cad[:3, 3] = TRACKER_MOUNT_M
    built = _random_pose(noise, TRACKER_MOUNT_ERROR_RAD, TRACKER_MOUNT_ERROR_M) if mount_error else np.eye(4)
    carried = [lc_T_s0 @ m for m in motions]
    real = tracker_readings(carried, invert(track_T_s_cad @ built), track_T_s_cad, noise)
    cams = for_video((rig.camera("left"), rig.camera("right")), resolution)
    detector = MarkerDetector(twin.task.aruco_dictionary)
    renderer = EndoscopeRenderer(twin)
    seen: dict[str, list[Array | None]] = {"left": [], "right": []}
    try:
        for k, lc_T_s in enumerate(carried):
            if progress:
                progress(f"  table V: pose {k + 1}/{n}")
            frames = [renderer.render_task_at(lc_T_s, k * frames_per_pose + f) for f in range(frames_per_pose)]
            for i, eye in enumerate(("left", "right")):
                try:
                    dets = [detector.detect(fr[i]) for fr in frames]
                    seen[eye].append(register_scene(dets, twin.task, cams[i], n_detect=N_DETECT).c_T_s)
                except RegistrationError as exc:
                    log.warning("table V: no %s registration at pose %d of %d (%s)", eye, k + 1, n, exc)
                    seen[eye].append(None)
    finally:
        renderer.release()
    out: dict[str, Any] = {
        "n": n,
        "frames_per_pose": frames_per_pose,
        "paper_motions": {
            "turn_deg_mean": TABLE_V_TURN_MEAN_DEG,
            "shift_mm_mean": TABLE_V_SHIFT_MEAN_M * 1e3,
            "distance_mm": TABLE_V_PAPER_DISTANCE_M * 1e3,
        },
        "distance_mm": distance_m * 1e3,
        "tracker": {
            "noise_mm": TRACKER_NOISE_M * 1e3,
            "noise_deg": float(np.degrees(TRACKER_NOISE_RAD)),
            "mount_error_mm": TRACKER_MOUNT_ERROR_M * 1e3 if mount_error else 0.0,
            "mount_error_deg": float(np.degrees(TRACKER_MOUNT_ERROR_RAD)) if mount_error else 0.0,
        },
    }
    for eye in ("left", "right"):
        kept = [k for k, e in enumerate(seen[eye]) if e is not None]
        if not kept or kept[0] != 0 or len(kept) - 1 < TABLE_V_MIN_POSES:
            raise DvstearError(
                f"table V: the {eye} eye registered {len(kept)} of {n} poses"
                + ("" if kept and kept[0] == 0 else " (not the base pose)")
            )
        est = [e for e in seen[eye] if e is not None]
        out[eye] = {
            **table_v_errors(est, [real[k] for k in kept]),
            "registration_alone": table_v_errors(est, [carried[k] for k in kept]),
            "compared": len(kept) - 1,
            "motions": _motion_stats([motions[k] for k in kept[1:]]),
        }
    return out


def _protocol(quick: bool) -> dict[str, Any]:
    return (
        {"board_views": 10, "n_fit": 10, "n_test": 4, "frames_per_pose": 1}
        if quick
        else {"board_views": 40, "n_fit": 31, "n_test": 10, "frames_per_pose": 3}
    )


def _resolution(quick: bool) -> tuple[int, int]:
    return (640, 360) if quick else (960, 540)


def paper_calibration(out: str, setup: str, seed: int, errors: str, quick: bool) -> dict[str, Any]:
    """Tables II-IV: the twin calibrated with the paper's protocol into ``out/rig`` (a task)."""
    import shutil

    rig_path = Path(out) / "rig"
    if rig_path.exists():  # a task run again starts from nothing
        shutil.rmtree(rig_path)
    report = calibrate_twin(
        setup=setup,
        seed=seed,
        resolution=_resolution(quick),
        rig=Rig(rig_path),
        error_model=ErrorModel.profile(errors),
        **_protocol(quick),
    )
    return {
        "calibration": report_dict(report),
        "latency_ms": report.latency.latency_ns * 1e-6 if report.latency else None,
        "true_latency_ms": report.true_latency_ms,
        "tables": report.tables(),
    }


def paper_recording(out: str, seed: int, errors: str, quick: bool, upstream: dict[str, Any]) -> str:
    """The expert recorded with the endoscope moving before and during it (a task, after the calibration)."""
    import shutil

    from dvstear.eval.end_to_end import DemoConfig, _record

    path = Path(out)
    demo = DemoConfig.protocol(path, quick, seed=seed, errors=errors)
    bag = path / "expert"
    if bag.exists():
        shutil.rmtree(bag)
    _record(demo, Rig(path / "rig"), bag, lambda _m: None)
    return str(bag)


def paper_table_i(out: str, quick: bool, upstream: dict[str, Any]) -> dict[str, Any]:
    (bag,) = upstream.values()
    return table_i(Rig(Path(out) / "rig"), Path(bag), n=8 if quick else 26)


def paper_table_v(
    out: str, setup: str, seed: int, errors: str, quick: bool, upstream: dict[str, Any]
) -> dict[str, Any]:
    return table_v(
        Rig(Path(out) / "rig"), setup, seed, errors, _resolution(quick), n=8 if quick else 29,
        frames_per_pose=3 if quick else N_FRAME,
    )  # fmt: skip


def paper_ghosts(
    out: str, setup: str, model: str, seed: int, errors: str, quick: bool, stereo: bool, upstream: dict[str, Any]
) -> dict[str, Any]:
    """The ghosts over ``setup`` with ``model``'s correction, the endoscope moving (a task)."""
    (bag,) = upstream.values()
    g = eval_ghost(
        Rig(Path(out) / "rig"),
        Path(bag),
        GhostEvalConfig(setup=setup, seed=seed + 1, errors=errors, correction=model, quick=quick, stereo=stereo),
    )
    return {k: g[k] for k in ("tip_error_mm", "angle_error_deg", "image_error_px", "ecm_rotation_deg")}


def paper_jobs(cfg: PaperConfig) -> list[Job]:
    """The paper's measurements as tasks: the calibration; the recording and Table V after it; Table I
    and each setup's ghosts after the recording."""
    out, q = str(cfg.out), cfg.quick
    who = {"robot": cfg.seed, "setup": cfg.setup, "errors": cfg.errors}
    models = ("rigid",) if cfg.correction == "rigid" else MODELS
    jobs = [
        Job("calibration", paper_calibration, (out, cfg.setup, cfg.seed, cfg.errors, q), identity=who),
        Job("expert", paper_recording, (out, cfg.seed, cfg.errors, q), deps=("calibration",), identity=who),
        Job("table_i", paper_table_i, (out, q), deps=("expert",), identity=who),
        Job("table_v", paper_table_v, (out, cfg.setup, cfg.seed, cfg.errors, q), deps=("calibration",), identity=who),
    ]
    jobs += [
        Job(
            f"ghosts/{setup}/{model}",
            paper_ghosts,
            (out, setup, model, cfg.seed, cfg.errors, q, cfg.correction != "rigid"),
            deps=("expert",),
            identity={**who, "novice_setup": setup, "correction": model},
        )
        for setup in cfg.ghost_setups
        for model in models
    ]
    return jobs


def run_paper(
    cfg: PaperConfig, progress: Callable[[str], None] | None = None, executor: ExecutorConfig | None = None
) -> dict[str, Any]:
    """Tables I-V, the ghosts over other setups with the endoscope moving, and an HTML report; the
    independent measurements as tasks on a Dask cluster (:func:`paper_jobs`)."""
    say = progress or (lambda _m: None)
    out = cfg.out
    out.mkdir(parents=True, exist_ok=True)
    say(
        f"the paper's measurements on the twin (setup {cfg.setup}, {cfg.errors} errors, "
        f"{'quick' if cfg.quick else 'paper'} protocol): calibration, the expert's recording, Tables I and V, ghosts"
    )
    report = run_jobs(paper_jobs(cfg), out, executor, say, name="paper")
    report.raise_for_failures()
    r = report.results
    cal = r["calibration"]["calibration"]
    say(r["calibration"]["tables"])
    doc = {
        "errors": cfg.errors,
        "error_model": ErrorModel.profile(cfg.errors).describe(),
        "setup": cfg.setup,
        "seed": cfg.seed,
        "quick": cfg.quick,
        "endoscope_moved": True,
        "table_i": r["table_i"],
        "table_ii": {eye: cal["intrinsics"][eye]["rms_px"] for eye in ("left", "right")},
        # the paper's Table II is OpenCV's tutorial metric (its code: RMS / 8 on its 8 x 8 board)
        "table_ii_tutorial_metric": {eye: cal["intrinsics"][eye].get("tutorial_error_px") for eye in ("left", "right")},
        "table_iii": {
            eye: {"l2": _ms(cal["hand_eye"][eye]["heldout_mm"]), "angle": _ms(cal["hand_eye"][eye]["heldout_deg"])}
            for eye in ("left", "right")
        },
        "table_iv": {
            key: {
                **{m: _ms(v["heldout_mm"] if m == "rigid" else v.get(f"{m}_heldout_mm", [])) for m in MODELS},
                "rigid_in_sample": _ms(v.get("fit_mm", [])),
            }
            for key, v in cal["api_correction"].items()
        },
        "table_v": r["table_v"],
        "temporal": {"latency_ms": r["calibration"]["latency_ms"], "true_mean_ms": r["calibration"]["true_latency_ms"]},
        "ghosts": {k[len("ghosts/") :]: v for k, v in sorted(r.items()) if k.startswith("ghosts/")},
        "paper": PAPER,
        "calibration_tables": r["calibration"]["tables"],
        "method": "the paper's (rigid correction, one-eye registration)" if cfg.correction == "rigid" else "both",
        "execution": report.to_dict(),
    }
    doc.update(beside_the_paper(doc))
    (out / "paper.json").write_text(json.dumps(doc, indent=2, default=float), encoding="utf-8")
    from dvstear.eval.paper_report import write_html

    doc["report"] = str(write_html(out, doc))
    return doc


def _beside(twin: float, paper: float) -> dict[str, Any]:
    ratio = twin / paper if paper else float("nan")
    return {"twin": twin, "paper": paper, "ratio": ratio, "within_half_to_double": bool(0.5 <= ratio <= 2.0)}


def beside_the_paper(doc: dict[str, Any]) -> dict[str, Any]:
    """Tables I, III, IV, V and the ghost tip error of the paper's method (the rigid correction),
    each twin figure beside the paper's with their ratio (``table_I``, ... keys)."""
    t4 = [v["rigid"]["mean"] for v in doc["table_iv"].values()]
    t4_in = [v["rigid_in_sample"]["mean"] for v in doc["table_iv"].values() if v.get("rigid_in_sample", {}).get("n")]
    ghosts = [
        float(np.mean([g["tip_error_mm"][p]["mean"] for p in g["tip_error_mm"]]))
        for k, g in doc["ghosts"].items()
        if k.endswith("/rigid")
    ]
    return {
        "table_I": {
            psm: _beside(doc["table_i"]["rigid"][psm]["l2"]["mean"], PAPER["table_i"][psm]["l2"][0])
            for psm in ("PSM1", "PSM3")
        },
        "table_III": {
            eye: _beside(doc["table_iii"][eye]["l2"]["mean"], PAPER["table_iii"][eye]["l2"][0])
            for eye in ("left", "right")
        },
        "table_IV": _beside(float(np.mean(t4)), 0.55),
        # the paper says 8 touches to fit and 8 others to test; the authors' published code reports
        # the residual on the touches it fitted (its test split is off, and would test on training
        # touches if on): that figure beside the paper's too
        "table_IV_in_sample": _beside(float(np.mean(t4_in)), 0.55) if t4_in else None,
        "table_V": {
            eye: _beside(doc["table_v"][eye]["l2"]["mean"], PAPER["table_v"][eye]["l2"][0]) for eye in ("left", "right")
        },
        "ghost_tip_error": _beside(float(np.mean(ghosts)), 3.86) if ghosts else None,
    }
