"""The twin's truth as a calibration: for demos and tests only, never for a figure about the method.

A figure made with these helpers measures the pipeline with perfect calibrations; it says nothing
about how well the calibrations themselves work. Anything made with them must say so.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dvstear.calibration.api_correction import kabsch_umeyama
from dvstear.calibration.collect import register_now
from dvstear.calibration.rig import Rig
from dvstear.chain import TaskCalibration, p_c_actual, p_ck_reported
from dvstear.sources.base import RobotSource, VideoSource

if TYPE_CHECKING:
    from dvstear.sim.twin import DVRKTwin

__all__ = ["oracle_api_correction", "oracle_calibration", "write_truth_rig"]


def oracle_api_correction(twin: DVRKTwin, psm: str, eye: str = "left") -> np.ndarray:
    """The API correction a perfect touch session would give on the twin (Kabsch on true tips).

    The tips are sampled along a touch of all the task's fiducials by the same cart (same setup,
    seed and error model), so they span the workspace even for an arm the task leaves idle. The
    touching point is the PSM's own instrument's jaw tip.
    """
    from dvstear.sim.cache import _oracle_cache_read, _oracle_cache_write

    touch = dataclasses.replace(twin, script=("touch", psm, tuple(twin.task.fiducials)), ecm_moves=())
    # what it is computed from: the touch session's plan, the endoscope (the true hand-eye), the
    # epoch (the stamps), the arm and the eye; the code is in the cache's own name
    key = repr(("oracle-api-correction", touch._plan_key, repr(touch.endoscope), touch.epoch_ns, psm, eye))
    cached = _oracle_cache_read(key)
    if cached is not None:
        return cached
    truth = touch.evaluation()
    ecm_T_c = truth.ecm_T_lc if eye == "left" else truth.ecm_T_rc
    c_T_s = truth.lc_T_s if eye == "left" else truth.rc_T_s
    tip = touch.geometry[psm].jaw_tip_psm
    stamps = [touch.epoch_ns + int(frac * touch.duration_ns) for frac in np.linspace(0.0, 1.0, 48)]
    states = touch.reported_arms(stamps, 10_000 + np.arange(len(stamps)))[psm]
    rep, act = [], []
    for stamp, state in zip(stamps, states, strict=True):
        assert state.measured_cp is not None  # the twin's reported samples always carry a pose
        rep.append(p_ck_reported(ecm_T_c, state.measured_cp, tip))
        p_s = (truth.s_T_psm(psm, stamp) @ np.append(tip, 1.0))[:3]
        act.append(p_c_actual(c_T_s(stamp), p_s[None])[0])
    T = kabsch_umeyama(np.array(rep), np.array(act))
    _oracle_cache_write(key, T)
    return T


def _latest_ecm_pose(robot: RobotSource) -> np.ndarray:
    from dvstear.calibration.session import latest_ecm

    return latest_ecm(robot).measured_cp  # type: ignore[return-value]


def oracle_calibration(
    twin: DVRKTwin, robot: RobotSource, video: VideoSource, psms: tuple[str, ...]
) -> TaskCalibration:
    """For demos without a rig: the twin's true intrinsics and hand-eye, a registration from its
    images, and the API correction a perfect touch session would give (Kabsch on true tips)."""
    truth = twin.evaluation()
    cams = (truth.stereo.left, truth.stereo.right)
    left, right, _ = register_now(video, twin.task, cams)
    cart_T_ecm = _latest_ecm_pose(robot)
    c_T_ck = {psm: oracle_api_correction(twin, psm) for psm in psms}
    return TaskCalibration(left.c_T_s, right.c_T_s, truth.ecm_T_lc, truth.ecm_T_rc, cart_T_ecm, c_T_ck)


def write_truth_rig(twin: DVRKTwin, path: str | Path) -> Rig:
    """A rig folder holding the twin's true calibrations (to drive a robot-side pipeline, e.g. over ROS)."""
    truth = twin.evaluation()
    rig = Rig(path)
    src = f"the twin's ground truth (setup {twin.setup.name})"
    for eye, cam, ecm_T_c in (
        ("left", truth.stereo.left, truth.ecm_T_lc),
        ("right", truth.stereo.right, truth.ecm_T_rc),
    ):
        rig.save_camera(eye, cam, src, {"rms_px": 0.0})
        rig.save_hand_eye(eye, ecm_T_c, src, {"heldout_mm": 0.0, "heldout_deg": 0.0})
        # fitted with the ECM at the setup's pose (the oracle's touches), as the console reports it
        cart_T_ecm = dataclasses.replace(twin, ecm_moves=()).reported_arm("ECM", twin.epoch_ns, 0).measured_cp
        for psm in twin.psm_names:
            rig.save_api_correction(
                psm,
                eye,
                oracle_api_correction(twin, psm, eye),
                src,
                {"heldout_mm": 0.0},
                cart_T_ecm=cart_T_ecm,
                ecm_T_c=ecm_T_c,
            )
    rig.save_stereo(truth.stereo.lc_T_rc, src, {"rms_px": 0.0})
    return rig
