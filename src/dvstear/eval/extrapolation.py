"""``dvstear eval extrapolation``: does a correction hold where it was not fitted?

On a real PSM (``shared/reference/dvrk-errors.md``), the pose-dependent correction fitted on the
first half of a tracked trajectory was worse on the second half than the rigid one (4.52 mm
against 2.41 mm). This measures the same on the twin, per robot and PSM: the arm's motion (the
expert's run; an arm the task leaves idle touches every fiducial instead, as in the tracker
protocol of :func:`dvstear.sim.stats.rigid_fit_residual`) is cut in two halves along the principal
axis of its tool path; touches are taken in one half (farthest-point spread, each measured with the
twin's touch error), both corrections are fitted on them, and each is evaluated against where the
tool really was over every sample of the **other** half.

Only the arm's kinematics enter (the touches are measured in the ECM frame, ``ecm_T_c = I``): the
camera side is the same for both corrections and would only add to both.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.calibration.api_correction import api_correction_from_touches
from dvstear.calibration.kinematic_correction import (
    Touches,
    fit_pose_correction,
    guard_pose_correction,
    spread_order,
)
from dvstear.chain import p_ck_reported
from dvstear.geometry.transforms import transform_points
from dvstear.sim.errors import ErrorModel
from dvstear.sim.twin import DVRKTwin

Array = NDArray[np.float64]

__all__ = ["ExtrapolationResult", "extrapolation", "extrapolation_summary"]

#: samples of the arm's motion per second
RATE_HZ = 20.0
#: touches taken in the fitted half (the rig's protocol touches 24 fiducials; 16 fit a half)
TOUCHES = 16


@dataclass(frozen=True)
class ExtrapolationResult:
    """Mean tip error (mm) over the half that was not touched, per correction."""

    robot_seed: int
    setup: str
    psm: str
    motion: str
    touched_half: str
    samples: int
    touches: int
    rigid_mm: float
    pose_mm: float  # the pose-dependent correction as fitted (no guard)
    rig_mm: float  # what the rig keeps: the pose correction held where it was fitted
    rigid_touched_mm: float  # on the touched half (where the fit was)
    rig_touched_mm: float
    pose_flags: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["pose_flags"] = list(self.pose_flags)
        return d


def _motion(twin: DVRKTwin, psm: str) -> tuple[DVRKTwin, str]:
    travel = np.ptp(twin.run.s_T_psm[psm][:, :3, 3], axis=0)
    if float(np.linalg.norm(travel)) < 0.005:
        return dataclasses.replace(
            twin, script=("touch", psm, tuple(twin.task.fiducials)), ecm_moves=()
        ), "fiducial tour"
    return twin, "expert run"


def extrapolation(
    robot_seed: int,
    psm: str,
    setup: str = "A",
    errors: str = "realistic",
    touched_half: str = "low",
    touches: int = TOUCHES,
) -> ExtrapolationResult:
    """Touch one half of ``psm``'s workspace (``low`` or ``high`` along its tool path's principal
    axis), evaluate the rigid, pose and rig (guarded) corrections on the other half."""
    model = ErrorModel.profile(errors)
    base = DVRKTwin(task="wire-chaser", setup=setup, seed=robot_seed, robot_seed=robot_seed, error_model=model)
    twin, motion = _motion(base, psm)
    truth = twin.evaluation()
    tip = twin.geometry[psm].jaw_tip_psm
    kin = twin.cart.psm(psm)
    stamps = twin.epoch_ns + np.arange(0, twin.duration_ns, int(1e9 / RATE_HZ), dtype=np.int64)
    n = stamps.size
    # the console's samples, every stamp at once (numbered: the same as one tick at a time)
    arms = twin.reported_arms(stamps, np.arange(n))
    ecm_T_psm = np.stack([s.measured_cp for s in arms[psm]])  # type: ignore[misc]
    joints = np.stack([s.joint_positions for s in arms[psm]])
    cart_T_ecm = np.stack([s.measured_cp for s in arms["ECM"]])  # type: ignore[misc]
    # where the tip really was, in the ECM frame the console reports (the camera frame here)
    true_T = truth.ecm_T_psm_many(psm, stamps)
    true_tip = true_T[:, :3, :3] @ tip + true_T[:, :3, 3]
    centre = true_tip.mean(axis=0)
    axis = np.linalg.svd(true_tip - centre)[2][0]
    along = (true_tip - centre) @ axis
    cut = float(np.median(along))
    low = along <= cut
    fit_half = low if touched_half == "low" else ~low
    cand = np.flatnonzero(fit_half)
    order = spread_order({str(i): true_tip[i] for i in cand})[:touches]
    chosen = np.sort(np.array([int(k) for k in order]))
    rng = np.random.default_rng([robot_seed, 53])
    p_meas = true_tip[chosen] + rng.normal(0.0, model.touch_error_m, (chosen.size, 3))  # each touch's own error
    t = Touches(p_meas, ecm_T_psm[chosen], joints[chosen], cart_T_ecm[chosen], joints, chosen)
    eye = np.eye(4)
    rigid = api_correction_from_touches(eye, eye, t.ecm_T_psm, t.p_s, tip)
    pose = fit_pose_correction(eye, eye, t, tip, kin, start_c_T_ck=rigid.c_T_ck)
    rig = guard_pose_correction(pose, rigid.c_T_ck, eye, t)

    def err(mask: Array) -> tuple[float, float, float]:
        idx = np.flatnonzero(mask)
        rep = p_ck_reported(eye, ecm_T_psm[idx], tip)
        e_rigid = np.linalg.norm(transform_points(rigid.c_T_ck, rep) - true_tip[idx], axis=1)
        out = []
        for corr in (pose, rig):
            leads = corr.joint.leads(joints)[idx]
            poses = corr.joint.ecm_T_psm_many(ecm_T_psm[idx], joints[idx], cart_T_ecm[idx], leads)
            p = transform_points(corr.c_T_ck, p_ck_reported(eye, poses, tip))
            out.append(float(np.linalg.norm(p - true_tip[idx], axis=1).mean() * 1e3))
        return float(e_rigid.mean() * 1e3), out[0], out[1]

    r_out, p_out, g_out = err(~fit_half)
    r_in, _, g_in = err(fit_half)
    return ExtrapolationResult(
        robot_seed,
        setup,
        psm,
        motion,
        touched_half,
        int((~fit_half).sum()),
        int(chosen.size),
        r_out,
        p_out,
        g_out,
        r_in,
        g_in,
        pose.flags,
    )


def extrapolation_summary(
    robots: list[int],
    psms: tuple[str, ...] = ("PSM1", "PSM3"),
    setup: str = "A",
    errors: str = "realistic",
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """:func:`extrapolation` over robots, PSMs and both halves; per PSM the means and how often the
    rig's correction was worse than the rigid one on the half it had not touched."""
    runs = []
    for seed in robots:
        for psm in psms:
            for half in ("low", "high"):
                r = extrapolation(seed, psm, setup, errors, half)
                if progress:
                    progress(
                        f"robot {seed} {psm} touched {half}: untouched half rigid {r.rigid_mm:.2f}, pose "
                        f"{r.pose_mm:.2f}, rig {r.rig_mm:.2f} mm"
                    )
                runs.append(r)
    per_psm = {}
    for psm in psms:
        rs = [r for r in runs if r.psm == psm]
        per_psm[psm] = {
            "rigid_mm": float(np.mean([r.rigid_mm for r in rs])),
            "pose_mm": float(np.mean([r.pose_mm for r in rs])),
            "rig_mm": float(np.mean([r.rig_mm for r in rs])),
            "rig_worse_than_rigid": int(sum(r.rig_mm > r.rigid_mm for r in rs)),
            "pose_worse_than_rigid": int(sum(r.pose_mm > r.rigid_mm for r in rs)),
            "runs": len(rs),
        }
    return {
        "setup": setup,
        "errors": errors,
        "endoscope": "still",
        "robots": list(robots),
        "per_psm": per_psm,
        "runs": [r.as_dict() for r in runs],
    }
