"""Is the twin's robot as far from rigid as a real one, and as far from the project's model?

The optical-tracker study of ``shared/reference/dvrk-errors.md`` (a real Classic PSM, 507 poses over
a 217 x 105 x 191 mm workspace, the wrist over its range) keeps a mean position error of 2.18 mm
after the best rigid fit of both unknown transforms; the project's pose-dependent model, fitted in
hindsight on all of those poses with its own functions, leaves 1.03 mm (a ratio of 0.47). This
runs the same protocol on the twin's arm:

- the arm moves through ``poses`` random configurations spanning a workspace of that size (yaw,
  pitch, insertion, and the roll and wrist over their ranges), minimum-jerk moves with a short
  hold at each (the reported joints are computed along the whole motion at 200 Hz: the history
  of the hysteresis and the inertial torques count);
- a tracker sees where the jaw tip really is (0.25 mm RMS, an NDI Polaris), the console reports
  the joints (with the twin's joint noise);
- ``rigid_fit_residual_mm``: after the best rigid fit of base and tracked point
  (:func:`dvstear.sim.stats.rigid_fit_of_tool`);
- ``family_fit_residual_mm``: what :func:`~dvstear.calibration.kinematic_correction.fit_pose_correction`
  leaves when fitted on every pose in hindsight (the model's best case: no extrapolation).

Only the arm enters (its base frame is where the tracker is fitted): the setup joints and the ECM
are rigid here and removed by either fit.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.calibration.kinematic_correction import Touches, fit_pose_correction
from dvstear.sim.stats import rigid_fit_of_tool
from dvstear.sim.twin import REPORT_RATE_HZ, DVRKTwin

Array = NDArray[np.float64]

__all__ = ["REAL_TRACKER_STUDY", "tracker_study"]

#: the real PSM's figures (``dvrk-errors.md``): after the rigid fit, and after the project's
#: pose-dependent model fitted in hindsight
REAL_TRACKER_STUDY = {
    "rigid_fit_residual_mm": {"mean": 2.18, "median": 2.12, "p95": 3.87, "max": 4.97},
    "family_fit_residual_mm": {"mean": 1.03},
    "ratio": 0.47,
}
#: the joint ranges the poses are drawn in: yaw and pitch (rad) and insertion (m) spanning about
#: 220 x 100 x 180 mm at the tip, the roll and the wrist over most of their ranges
POSE_RANGES = np.array([(-0.6, 0.6), (-0.3, 0.3), (0.07, 0.23), (-2.5, 2.5), (-1.2, 1.2), (-1.2, 1.2)])
TRACKER_NOISE_M = 0.00025
#: the most joint speed of a move (rad/s, m/s): a careful operator or a scripted arm
SPEED = np.array([0.5, 0.5, 0.05, 2.0, 2.0, 2.0])
HOLD_S = 0.3


def _stats(e_mm: Array) -> dict[str, float]:
    return {
        "mean": float(e_mm.mean()),
        "median": float(np.median(e_mm)),
        "p95": float(np.percentile(e_mm, 95)),
        "max": float(e_mm.max()),
    }


def _path(q_poses: Array) -> tuple[Array, Array, NDArray[np.intp]]:
    """Minimum-jerk moves through ``q_poses`` with a hold at each: (t, q, index of each hold's end)."""
    dt = 1.0 / REPORT_RATE_HZ
    hold = max(1, round(HOLD_S / dt))
    qs: list[Array] = [q_poses[:1]]
    rec = []
    n = 1
    for a, b in itertools.pairwise(q_poses):
        qs.append(np.broadcast_to(a, (hold, a.size)))
        n += hold
        rec.append(n - 1)
        dur = max(0.2, float(np.max(np.abs(b - a) * 1.875 / SPEED)))  # min-jerk peak speed 1.875 x mean
        steps = max(2, round(dur / dt))
        s = np.arange(1, steps + 1) / steps
        w = 10 * s**3 - 15 * s**4 + 6 * s**5
        qs.append(a + w[:, None] * (b - a))
        n += steps
    qs.append(np.broadcast_to(q_poses[-1], (hold, q_poses.shape[1])))
    n += hold
    rec.append(n - 1)
    # the clock as a sum of steps in order (as a running t += dt would give)
    t = np.concatenate([[0.0], np.cumsum(np.full(n - 1, dt))])
    return t, np.concatenate(qs), np.asarray(rec)


def tracker_study(twin: DVRKTwin, arm: str, poses: int = 507, family_poses: int = 200) -> dict[str, Any]:
    """The tracker protocol on one arm of ``twin``'s robot (see the module docstring)."""
    model = twin.error_model
    robot_seed = twin.robot_seed
    phys = twin.robot_physics.psm[arm]
    kin = twin.cart.psm(arm)
    tip = twin.geometry[arm].jaw_tip_psm
    g = twin.gravity_rcm(arm)
    rng = np.random.default_rng([robot_seed, 61, poses])
    lo, hi = POSE_RANGES[:, 0], POSE_RANGES[:, 1]
    q_poses = lo + (hi - lo) * rng.uniform(size=(poses, 6))
    t, q, rec = _path(q_poses)
    reported = phys.reported_joints(t, q, g)
    reported[rec] += rng.normal(size=(rec.size, 6)) * np.array(
        [model.joint_noise_rad, model.joint_noise_rad, model.joint_noise_m, *([model.joint_noise_rad] * 3)]
    )
    true = phys.true_pose(q[rec], g)
    true_tip = true[:, :3, :3] @ tip + true[:, :3, 3] + rng.normal(0.0, TRACKER_NOISE_M / np.sqrt(3), (rec.size, 3))
    rep_poses = kin.fk(reported[rec])
    rigid = rigid_fit_of_tool(rep_poses, true_tip, tip)

    # the model fitted in hindsight on (a spread subset of) every pose: the arm's base is the
    # "camera" here (ecm_T_c = I, the registration the identity); gravity from the base's tilt
    cart_T_rcm = twin.cart_T_rcm_true[arm]
    pick = np.linspace(0, rec.size - 1, min(family_poses, rec.size)).round().astype(int)
    stream_step = max(1, round(REPORT_RATE_HZ / 10.0))  # the joints' history at 10 Hz, every hold kept
    keep = np.union1d(np.arange(0, t.size, stream_step), rec[pick])
    touches = Touches(
        p_s=true_tip[pick],
        ecm_T_psm=rep_poses[pick],
        joints=reported[rec][pick],
        cart_T_ecm=np.broadcast_to(cart_T_rcm, (pick.size, 4, 4)).copy(),
        joint_stream=reported[keep],
        stream_index=np.searchsorted(keep, rec[pick]),
    )
    eye = np.eye(4)
    from dvstear.calibration.api_correction import kabsch_umeyama

    start = kabsch_umeyama(rep_poses[pick][:, :3, :3] @ tip + rep_poses[pick][:, :3, 3], true_tip[pick])
    family = fit_pose_correction(eye, eye, touches, tip, kin, start_c_T_ck=start)
    fam = _stats(family.fit_residual_mm)
    return {
        "robot_seed": robot_seed,
        "arm": arm,
        "setup": twin.setup.name,
        "errors": model.name,
        "poses": int(rec.size),
        "raw_mm_mean": rigid.raw_mm_mean,
        "rigid_fit_residual_mm": {"mean": rigid.mean, "median": rigid.median, "p95": rigid.p95, "max": rigid.max},
        "family_fit_residual_mm": fam,
        "family_poses": int(pick.size),
        "ratio": fam["mean"] / rigid.mean if rigid.mean > 0 else float("nan"),
        "family_flags": list(family.flags),
    }
