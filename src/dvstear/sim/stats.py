"""Statistics of the twin's reported-against-true kinematics (what the error model produces)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dvstear.geometry.transforms import rotation_angle_between
from dvstear.sim.twin import DVRKTwin

__all__ = ["PoseErrorStats", "reported_pose_errors"]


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
    d = np.empty((stamps.size, 3))
    ang = np.empty(stamps.size)
    inst = np.empty(stamps.size)
    inst_ang = np.empty(stamps.size)
    for i, stamp in enumerate(stamps):
        state = twin.reported_arm(arm, int(stamp), i)
        rep = state.measured_cp
        assert rep is not None
        true = truth.ecm_T_psm(arm, int(stamp))
        d[i] = rep[:3, 3] - true[:3, 3]  # in the ECM tip frame, per axis
        ang[i] = float(rotation_angle_between(rep, true))
        cart_T_psm_rep = twin.cart_T_rcm_true[arm] @ twin.cart.psm(arm).fk(state.joint_positions)
        cart_T_psm_true = twin.true_cart_T_psm(arm, int(stamp))
        inst[i] = np.linalg.norm(cart_T_psm_rep[:3, 3] - cart_T_psm_true[:3, 3]) * 1e3
        inst_ang[i] = float(rotation_angle_between(cart_T_psm_rep, cart_T_psm_true))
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
