"""Statistics of the twin's reported-against-true kinematics (what the error model produces)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dvstear.geometry.transforms import rotation_angle_between
from dvstear.sim.twin import DVRKTwin

__all__ = ["PoseErrorStats", "RigidFitResidual", "reported_pose_errors", "rigid_fit_of_tool", "rigid_fit_residual"]


@dataclass(frozen=True)
class PoseErrorStats:
    """Reported-vs-true ``ecm_T_psm`` errors of one arm over a run (millimetres, degrees)."""

    arm: str
    samples: int
    l2_mm_mean: float
    l2_mm_std: float
    l2_mm_min: float
    l2_mm_max: float
    axis_mm_mean: tuple[float, float, float]
    angle_deg_mean: float
    angle_deg_std: float
    # the instrument-level part (compliance, cable stretch, noise): reported joints on the true
    # setup joints against the truth
    instrument_mm_mean: float
    instrument_mm_max: float
    instrument_deg_mean: float


def reported_pose_errors(twin: DVRKTwin, arm: str, step_s: float = 0.25) -> PoseErrorStats:
    truth = twin.evaluation()
    stamps = twin.epoch_ns + np.arange(0, twin.duration_ns, int(step_s * 1e9), dtype=np.int64)
    # every stamp at once (the same samples as one by one: the twin's messages are numbered)
    states = twin.reported_arms(stamps, np.arange(stamps.size))[arm]
    rep = np.stack([s.measured_cp for s in states])  # type: ignore[misc]
    true = truth.ecm_T_psm_many(arm, stamps)
    d = rep[:, :3, 3] - true[:, :3, 3]  # in the ECM tip frame, per axis
    ang = np.asarray(rotation_angle_between(rep, true))
    cart_T_psm_rep = twin.cart_T_rcm_true[arm] @ twin.cart.psm(arm).fk(np.stack([s.joint_positions for s in states]))
    cart_T_psm_true = twin.true_cart_T_psm_many(arm, stamps)
    inst = np.linalg.norm(cart_T_psm_rep[:, :3, 3] - cart_T_psm_true[:, :3, 3], axis=1) * 1e3
    inst_ang = np.asarray(rotation_angle_between(cart_T_psm_rep, cart_T_psm_true))
    l2 = np.linalg.norm(d, axis=1) * 1e3
    return PoseErrorStats(
        arm=arm,
        samples=int(stamps.size),
        l2_mm_mean=float(l2.mean()),
        l2_mm_std=float(l2.std()),
        l2_mm_min=float(l2.min()),
        l2_mm_max=float(l2.max()),
        axis_mm_mean=tuple(float(v) for v in np.abs(d).mean(axis=0) * 1e3),  # type: ignore[arg-type]
        angle_deg_mean=float(np.degrees(ang.mean())),
        angle_deg_std=float(np.degrees(ang.std())),
        instrument_mm_mean=float(inst.mean()),
        instrument_mm_max=float(inst.max()),
        instrument_deg_mean=float(np.degrees(inst_ang.mean())),
    )


@dataclass(frozen=True)
class RigidFitResidual:
    """What no rigid correction removes: true vs reported tool positions after the best rigid fit (mm)."""

    arm: str
    #: "expert run" or, for an arm the task leaves idle, "fiducial tour" (see rigid_fit_residual)
    motion: str
    samples: int
    raw_mm_mean: float
    mean: float
    median: float
    p95: float
    max: float

    def as_dict(self) -> dict[str, float | int | str]:
        return {
            "motion": self.motion,
            "samples": self.samples,
            "raw_mm_mean": self.raw_mm_mean,
            "mean": self.mean,
            "median": self.median,
            "p95": self.p95,
            "max": self.max,
        }


def rigid_fit_residual(twin: DVRKTwin, arm: str, step_s: float = 0.1) -> RigidFitResidual:
    """The protocol of the optical-tracker study of ``dvrk-errors.md`` on the twin's run.

    A tracked point on the tool (here its jaw tip, where the truth is known) against the reported
    ``measured_cp`` (in the ECM frame, as the console publishes it), after the best rigid fit of
    both unknowns: the tracker-to-base transform (6 parameters) and the tracked point in the tool
    frame (3). Least squares on all samples (scipy's ``least_squares``), started from the nominal
    tip and a Kabsch fit.

    An arm that stays still over the run (less than 5 mm of travel: PSM3 in the wire-chaser) has a
    constant error that any rigid fit removes; the statistic would say nothing about the robot. Such
    an arm is measured over the twin's touch of every fiducial of the task instead
    (``motion = "fiducial tour"``), as a tracker study would move it.
    """
    import dataclasses

    motion = "expert run"
    travel = np.ptp(twin.run.s_T_psm[arm][:, :3, 3], axis=0)
    if float(np.linalg.norm(travel)) < 0.005:
        twin = dataclasses.replace(twin, script=("touch", arm, tuple(twin.task.fiducials)), ecm_moves=())
        motion = "fiducial tour"
    truth = twin.evaluation()
    tip = twin.geometry[arm].jaw_tip_psm
    stamps = twin.epoch_ns + np.arange(0, twin.duration_ns, int(step_s * 1e9), dtype=np.int64)
    states = twin.reported_arms(stamps, np.arange(stamps.size))[arm]  # (as one by one: numbered samples)
    rep = np.stack([s.measured_cp for s in states])  # type: ignore[misc]
    true = truth.ecm_T_psm_many(arm, stamps)
    true_tip = true[:, :3, :3] @ tip + true[:, :3, 3]
    fit = rigid_fit_of_tool(rep, true_tip, tip)
    return RigidFitResidual(arm, motion, int(stamps.size), fit.raw_mm_mean, fit.mean, fit.median, fit.p95, fit.max)


def rigid_fit_of_tool(rep: np.ndarray, true_tip: np.ndarray, tip: np.ndarray) -> RigidFitResidual:
    """The best rigid fit of reported tool poses ``rep`` (N, 4, 4) onto tracked points ``true_tip``
    (N, 3), with the tracked point in the tool frame unknown (started at ``tip``): residuals in mm."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    from dvstear.calibration.api_correction import kabsch_umeyama

    rep_tip = rep[:, :3, :3] @ tip + rep[:, :3, 3]
    raw = np.linalg.norm(rep_tip - true_tip, axis=1) * 1e3
    T0 = kabsch_umeyama(rep_tip, true_tip)

    def residual(x: np.ndarray) -> np.ndarray:
        R = Rotation.from_rotvec(x[:3]).as_matrix()
        p = rep[:, :3, :3] @ x[6:9] + rep[:, :3, 3]
        return (p @ R.T + x[3:6] - true_tip).ravel()

    x0 = np.concatenate([Rotation.from_matrix(T0[:3, :3]).as_rotvec(), T0[:3, 3], tip])
    sol = least_squares(residual, x0, x_scale=np.r_[[0.01] * 3, [0.001] * 6])
    d = np.linalg.norm(sol.fun.reshape(-1, 3), axis=1) * 1e3
    return RigidFitResidual(
        "",
        "",
        len(d),
        float(raw.mean()),
        float(d.mean()),
        float(np.median(d)),
        float(np.percentile(d, 95)),
        float(d.max()),
    )
