"""``dvstear eval ghost``: how well a recording's ghosts sit on the twin, with the endoscope moving.

A recording made on the twin (its metadata says which twin: setup, seed, robot, error profile,
ECM moves) is replayed over another setup of the same robot: the novice side registers the task
from rendered images with the rig's cameras and hand-eye, then the operator moves the endoscope
during the playback (clutch and camera pedal, tens of degrees, :func:`camera_moves`), and eq. 3
follows it from the reported ECM kinematics. At every played frame the ghost's jaw tip is compared
with where the expert's really was (:mod:`dvstear.eval.ghost_accuracy`): the images the ghost is
drawn on are late by the video's latency, which the rig's temporal calibration compensates when it
has one.

Only the registration frames are rendered: the geometry of a ghost does not depend on drawing it
(``dvstear demo`` draws them). The rig is the robot's calibration in both sessions: the
recording's task-frame poses are made again from its raw kinematics with the rig's hand-eye and
corrections (its choice, or ``correction``: ``rigid``, ``pose``, ``none``) carried to the
recording's registration, so a rig whose hand-eye or correction is off shows it in the recording's
part of the error too, as it would have recorded with it. ``as_recorded`` replays the poses the
recording stored instead.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dvstear.backends import SourceConfig, open_sources
from dvstear.calibration.rig import Rig
from dvstear.calibration.session import session_calibration
from dvstear.camera.model import for_video
from dvstear.chain import TaskCalibration
from dvstear.errors import DvstearError
from dvstear.eval.ghost_accuracy import GhostErrors, ghost_errors, summary
from dvstear.geometry.interpolation import PoseSeries
from dvstear.geometry.transforms import rotation_angle_between
from dvstear.playback.rcm import RcmGhostTrajectory, shaft_rcm_distance_m
from dvstear.playback.session import rcm_trajectory
from dvstear.playback.trajectory import GhostTrajectory, calibration_from_metadata, calibration_from_rig
from dvstear.recording.reader import Recording, read_recording
from dvstear.registration.scene import N_FRAME
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.errors import ErrorModel
from dvstear.sim.expert import NOVICE
from dvstear.sim.twin import DVRKTwin, EcmMove, TwinTruth
from dvstear.sources.base import ArmState
from dvstear.tasks.definition import task_from_dict

__all__ = ["ABLATIONS", "GhostEvalConfig", "ablation", "camera_moves", "eval_ghost", "expert_twin", "novice_twin"]

#: the corrections turned off one at a time (name -> GhostEvalConfig changes)
ABLATIONS: dict[str, dict[str, Any]] = {
    "pose correction, temporal calibration (default)": {"correction": "pose"},
    "pose correction, no temporal calibration": {"correction": "pose", "temporal": False},
    "rigid correction (the paper's)": {"correction": "rigid"},
    "rigid correction, no temporal calibration": {"correction": "rigid", "temporal": False},
    "no API correction": {"correction": "none"},
    "pose correction, endoscope still": {"correction": "pose", "ecm_moves": False},
    "pose correction, one-eye registration in playback (the paper's)": {"correction": "pose", "stereo": False},
}


@dataclass(frozen=True)
class GhostEvalConfig:
    setup: str = "B"
    seed: int = 1
    errors: str = "realistic"
    correction: str | None = None  # None: as recorded; "none": no API correction at all
    #: use the rig's temporal calibration (the video's latency) for eq. 3
    temporal: bool = True
    fps: float = 10.0
    speed: float = 1.0
    quick: bool = False
    ecm_moves: bool = True
    #: register the novice's task with both eyes (the rig's stereo calibration); False: each eye alone
    stereo: bool = True
    #: seconds of the recording to play (None: all; --quick: 12 s)
    play_s: float | None = None
    #: ``expert`` (the paper's ghost) or ``rcm`` (held by the novice's arm, :mod:`dvstear.playback.rcm`)
    ghost: str = "expert"
    #: replay the task-frame poses the recording stored instead of making them again with the rig
    #: (with ``correction="none"``: its own constants without their correction)
    as_recorded: bool = False
    #: the novice's session makes its own API correction first (its setup joints are not the
    #: expert's): what the live arm's kinematics need (the rcm ghost); None: only for ``rcm``
    novice_api: bool | None = None


def camera_moves(
    duration_s: float, rng: np.random.Generator, before: bool = True, start_s: float = 0.0
) -> tuple[EcmMove, ...]:
    """How a surgeon moves the endoscope in a session: once before the start (so the registration is
    at another pose than anything before it), then twice during the run, 1.5 s each, the camera
    pedal held. Joint changes (yaw, pitch, insertion, roll) of up to about 0.1 rad, 0.07 rad, 1 cm
    and 0.4 rad: together about 30 to 40 degrees from the registration pose, the task kept in view.
    The moves during the run are at a quarter and 60 % of ``duration_s`` after ``start_s``.
    """

    def sign() -> float:
        return float(rng.choice([-1.0, 1.0]))

    moves = []
    if before:
        moves.append(EcmMove(-4.0, 1.5, (0.05 * sign(), 0.03 * sign(), 0.004 * sign(), 0.15 * sign())))
    first = (rng.uniform(0.06, 0.1) * sign(), rng.uniform(0.03, 0.06) * sign(), 0.008 * sign(), 0.42 * sign())
    second = (-0.8 * first[0], rng.uniform(0.03, 0.07) * sign(), -first[2], rng.uniform(0.18, 0.25) * np.sign(first[3]))
    moves.append(EcmMove(start_s + 0.25 * duration_s, 1.5, tuple(float(v) for v in first)))  # type: ignore[arg-type]
    moves.append(EcmMove(start_s + 0.6 * duration_s, 1.5, tuple(float(v) for v in second)))  # type: ignore[arg-type]
    return tuple(moves)


def novice_twin(expert: DVRKTwin, cfg: GhostEvalConfig, wall_s: float, resolution: tuple[int, int]) -> DVRKTwin:
    """The novice's session on the expert's robot in ``cfg.setup``, the endoscope moved as a surgeon does."""
    # the playback starts once the task is registered (N_FRAME frames): the moves come after
    start_s = (N_FRAME + 2) / cfg.fps + 0.3
    moves = camera_moves(wall_s, np.random.default_rng([cfg.seed, 29]), start_s=start_s) if cfg.ecm_moves else ()
    return DVRKTwin(
        task=expert.task,
        setup=cfg.setup,
        seed=cfg.seed,
        performer=NOVICE,
        error_model=ErrorModel.profile(cfg.errors),
        endoscope=EndoscopeConfig(width=resolution[0], height=resolution[1]),
        ecm_moves=moves,
        robot_seed=expert.robot_seed,  # the same dVRK (the rig is its calibration)
    )


def expert_twin(rec: Recording) -> DVRKTwin:
    """The twin a recording was made on (its truth is the reference), refusing what would be circular."""
    md = rec.metadata
    if md.get("oracle_calibration"):
        raise DvstearError(
            f"{rec.path} was recorded with --oracle (the twin's truth as its calibration): a figure from it "
            "would say nothing about the method; record with --rig"
        )
    if "twin" not in md:
        raise DvstearError(f"{rec.path} was not recorded on the twin: there is no truth to compare it with")
    task = task_from_dict(md["task"], source=f"{rec.path} (metadata)")
    return DVRKTwin.from_description(md["twin"], task)


def eval_ghost(
    rig: Rig, recording: str | Path, cfg: GhostEvalConfig, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Replay ``recording`` over the twin in ``cfg.setup`` with the ECM moving; ghost errors against truth."""
    say = progress or (lambda _m: None)
    rec = read_recording(recording)
    expert = expert_twin(rec)
    calibration: TaskCalibration | None = None
    recorded_model = str(rec.metadata.get("correction_model", "rigid"))
    if cfg.as_recorded:
        # the poses the recording stored (made with the rig of its day); the rig for the playback
        if cfg.correction == "none":  # its own constants without their correction
            calibration = calibration_from_metadata(rec, api_correction=False)
        elif cfg.correction:
            raise DvstearError(
                "as recorded, the recording's poses keep the correction they were made with "
                f"({recorded_model}); to make them again with the rig's {cfg.correction} one, leave out --as-recorded"
            )
        model = cfg.correction or recorded_model
    else:
        # the rig is this dVRK's calibration in both sessions: its hand-eye and corrections make
        # the recording's task-frame poses again from the raw kinematics (the same poses where it
        # is the rig the recording was made with)
        calibration = calibration_from_rig(rec, rig, cfg.correction)
        model = cfg.correction or _rig_model(rig, tuple(calibration.c_T_ck_left), recorded_model)
    traj = GhostTrajectory.from_recording(rec, calibration=calibration)
    play_s = cfg.play_s if cfg.play_s is not None else (12.0 if cfg.quick else None)
    duration_ns = traj.duration_ns if play_s is None else min(traj.duration_ns, int(play_s * 1e9 * cfg.speed))
    wall_s = duration_ns * 1e-9 / cfg.speed
    width, height = rig.camera("left").size
    if cfg.quick:
        width, height = min(width, 640), min(height, 360)
    novice = novice_twin(expert, cfg, wall_s, (width, height))
    moves = novice.ecm_moves
    say(
        f"setup {cfg.setup}: registering the task ({width}x{height}), "
        f"then {wall_s:.0f} s of playback at {cfg.fps:g} fps"
    )
    cams = (rig.camera("left"), rig.camera("right"))
    cams = for_video(cams, (width, height))
    latency_ns = rig.video_latency_ns() if cfg.temporal and rig.has_video_latency() else 0
    novice_api = cfg.ghost == "rcm" if cfg.novice_api is None else cfg.novice_api
    session_rig = novice_session_rig(rig, novice, say) if novice_api else rig
    with open_sources("sim", SourceConfig(twin=novice, video_fps=cfg.fps)) as src:
        cal, _ = session_calibration(
            session_rig, src.robot, src.require_video(), novice.task, src.psms, src.tools, stereo=cfg.stereo
        )
        reg_ns = src.robot.clock.now_ns()
        shown = rcm_trajectory(traj, cal, src, traj.psms) if cfg.ghost == "rcm" else traj
        # the reported ECM poses over the playback, as the player reads them
        stamps, poses = [], []
        end = reg_ns + int(wall_s * 1e9) + 200_000_000
        while src.robot.clock.now_ns() < end:
            for m in src.robot.read(timeout_s=0.5):
                if isinstance(m, ArmState) and m.arm == "ECM" and m.measured_cp is not None:
                    stamps.append(m.stamp_ns)
                    poses.append(m.measured_cp)
    ecm = PoseSeries(np.asarray(stamps, dtype=np.int64), np.stack(poses))
    n = int(wall_s * cfg.fps)
    frames = []
    truth = novice.evaluation()
    reg_true = truth.cart_T_ecm(truth.capture_ns(reg_ns))
    rotation = 0.0
    for k in range(n):
        video_ns = reg_ns + round(k * 1e9 / cfg.fps)
        rec_ns = traj.start_ns + int((video_ns - reg_ns) * cfg.speed)
        frames.append((video_ns, rec_ns, ecm.at(video_ns - latency_ns, extrapolate="clamp")))
        seen = truth.cart_T_ecm(truth.capture_ns(video_ns))
        rotation = max(rotation, float(np.degrees(rotation_angle_between(reg_true[:3, :3], seen[:3, :3]))))
    errs: GhostErrors = ghost_errors(shown, cal, cams, expert.evaluation(), truth, frames)
    doc: dict[str, Any] = summary(errs)
    doc["ghost"] = cfg.ghost
    doc["shaft_rcm_distance_mm"] = shaft_rcm_distances(shown, cal, truth, frames)
    if isinstance(shown, RcmGhostTrajectory):
        # the shaft passes through the RCM as the novice's kinematics place it (by construction);
        # how far that is from the true pivot is the kinematics' (and the correction's) error there
        # the paper's ghost on the same frames, for comparison: where its shaft passes
        doc["expert_shaft_rcm_distance_mm"] = shaft_rcm_distances(traj, cal, truth, frames)
        doc["rcm_estimate_error_mm"] = {
            p: float(np.linalg.norm(shown.s_T_rcm[p][:3, 3] - truth.s_p_rcm(p)) * 1e3) for p in shown.psms
        }
        doc["shaft_estimated_rcm_distance_mm"] = {
            p: max(
                (
                    shaft_rcm_distance_m(parts[0], shown.s_T_rcm[p][:3, 3]) * 1e3
                    for _, rec_ns, _ in frames
                    if (parts := shown.parts_s(p, rec_ns)) is not None
                ),
                default=float("nan"),
            )
            for p in shown.psms
        }
        from dvstear.playback.session import reach_summary

        doc["rcm_reach"] = {
            p: reach_summary(
                [(r.position_mm, r.angle_deg, r.warn) for _, rec_ns, _ in frames if (r := shown.reach(p, rec_ns))]
            )
            for p in shown.psms
        }
    pooled = np.concatenate([errs.arrays(p)["tip_mm"] for p in errs.tip_mm]) if errs.tip_mm else np.zeros(0)
    doc.update(
        {
            # every PSM's frames together (what "the ghost error" of a session is)
            "tip_error_mm_pooled": {
                "mean": float(pooled.mean()) if pooled.size else float("nan"),
                "p95": float(np.percentile(pooled, 95)) if pooled.size else float("nan"),
                "n": int(pooled.size),
            },
            "ecm_rotation_deg": rotation,
            "ecm_moved": bool(moves),
            "errors": cfg.errors,
            "novice_api_correction": novice_api,
            "correction": model,
            "recording_poses": "as recorded" if cfg.as_recorded else "made again with the rig",
            "setup": cfg.setup,
            "seed": cfg.seed,
            "frames": n,
            "played_s": wall_s,
            "video_latency_compensated_ms": latency_ns * 1e-6,
            "expert": {k: v for k, v in rec.metadata["twin"].items() if k != "ecm_moves"}
            | {"ecm_moves": len(rec.metadata["twin"].get("ecm_moves", []))},
            "recording": str(rec.path),
            "rig": str(rig.path),
        }
    )
    return doc


def _rig_model(rig: Rig, psms: tuple[str, ...], fallback: str) -> str:
    """The correction the rig chooses for ``psms`` (one name, or each PSM's)."""
    from dvstear.calibration.rig import RigError

    try:
        used = {p: rig.correction_model(p) for p in psms}
    except RigError:
        return fallback
    names = set(used.values())
    return names.pop() if len(names) == 1 else ", ".join(f"{p} {m}" for p, m in used.items())


def novice_session_rig(rig: Rig, novice: DVRKTwin, say: Callable[[str], None]) -> Rig:
    """A copy of ``rig`` with the API correction of ``novice``'s own session (a temporary folder):
    the live arms' kinematics are corrected for the setup joints they are at."""
    import shutil
    import tempfile

    from dvstear.eval.twin_calibration import twin_session_api_correction

    folder = Path(tempfile.mkdtemp(prefix="dvstear-session-rig-")) / "rig"
    shutil.copytree(rig.path, folder)
    session = Rig(folder)
    twin_session_api_correction(session, novice, progress=say)
    return session


def shaft_rcm_distances(
    traj: GhostTrajectory, cal: TaskCalibration, truth: TwinTruth, frames: list[tuple[int, int, Any]]
) -> dict[str, dict[str, float]]:
    """Per PSM, how far the drawn ghost's shaft axis passes from the novice arm's true RCM (mm), in
    the true task frame (the ghost as the true camera sees where it is drawn, as in
    :func:`~dvstear.eval.ghost_accuracy.ghost_errors`)."""
    from dvstear.geometry.transforms import invert

    out = {}
    for psm in traj.psms:
        rcm = truth.s_p_rcm(psm)
        d = []
        for video_ns, rec_ns, cart_T_ecm in frames:
            parts = traj.parts_s(psm, rec_ns)
            if parts is None:
                continue
            seen = truth.lc_T_s(truth.capture_ns(video_ns))
            d.append(shaft_rcm_distance_m(invert(seen) @ cal.lc_T_s(cart_T_ecm) @ parts[0], rcm) * 1e3)
        v = np.asarray(d)
        out[psm] = (
            {"mean": float(v.mean()), "p95": float(np.percentile(v, 95)), "max": float(v.max()), "n": int(v.size)}
            if v.size
            else {"mean": float("nan"), "p95": float("nan"), "max": float("nan"), "n": 0}
        )
    return out


def ablation(
    rig: Rig, recording: str | Path, base: GhostEvalConfig, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """:func:`eval_ghost` with each correction turned off in turn (:data:`ABLATIONS`)."""
    import dataclasses

    out: dict[str, Any] = {}
    for name, change in ABLATIONS.items():
        if progress:
            progress(name)
        doc = eval_ghost(rig, recording, dataclasses.replace(base, **change))
        out[name] = {k: doc[k] for k in ("tip_error_mm", "angle_error_deg", "ecm_rotation_deg", "correction")}
        out[name]["video_latency_compensated_ms"] = doc["video_latency_compensated_ms"]
    return out
