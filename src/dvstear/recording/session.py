"""Setting up a recording session: the constants of eq. 1 from a rig folder and a registration now."""

from __future__ import annotations

import numpy as np

from dvstear.calibration.api_correction import kabsch_umeyama
from dvstear.calibration.collect import register_now
from dvstear.calibration.rig import Rig, RigError
from dvstear.chain import TaskCalibration
from dvstear.geometry.transforms import invert
from dvstear.sources.base import ArmState, RobotSource, SourceError, VideoSource
from dvstear.tasks.definition import TaskDefinition

__all__ = ["oracle_api_correction", "oracle_calibration", "session_calibration", "write_truth_rig"]


def _latest_ecm(robot: RobotSource, tries: int = 50) -> ArmState:
    for _ in range(tries):
        robot.read(timeout_s=0.05)
        ecm = robot.latest("ECM")
        if ecm is not None and ecm.measured_cp is not None:
            return ecm
    raise SourceError("no valid /ECM/measured_cp from the robot; is the console running?")


def session_calibration(
    rig: Rig, robot: RobotSource, video: VideoSource, task: TaskDefinition, psms: tuple[str, ...]
) -> tuple[TaskCalibration, dict[str, np.ndarray]]:
    """Register the task now (Algorithm 1, both eyes) and combine it with the rig's calibrations.

    Returns the calibration (left-camera chain, as recorded) and the right-eye ``T_cor`` per PSM.
    """
    cams = (rig.camera("left"), rig.camera("right"))
    left, right, _ = register_now(video, task, cams)
    ecm = _latest_ecm(robot)
    T_left, T_right = {}, {}
    for psm in psms:
        try:
            T_left[psm], T_right[psm] = rig.T_cor(psm, "left"), rig.T_cor(psm, "right")
        except RigError:
            T_left[psm] = T_right[psm] = np.eye(4)
    cal = TaskCalibration(left.c_T_s, right.c_T_s, rig.ecm_T_c("left"), rig.ecm_T_c("right"), ecm.measured_cp, T_left)  # type: ignore[arg-type]
    return cal, T_right


def oracle_api_correction(twin, psm: str, eye: str = "left") -> np.ndarray:  # type: ignore[no-untyped-def]
    """The API correction a perfect touch session would give on the twin (Kabsch on true tips).

    The tips are sampled along a touch of all the task's fiducials by the same cart (same setup,
    seed and error model), so they span the workspace even for an arm the task leaves idle.
    """
    import dataclasses

    touch = dataclasses.replace(twin, script=("touch", psm, tuple(twin.task.fiducials)), ecm_moves=())
    truth = touch.evaluation()
    ecm_T_c = truth.ecm_T_lc if eye == "left" else truth.ecm_T_rc
    c_T_s = truth.lc_T_s if eye == "left" else truth.rc_T_s
    tip = np.array([0.0, 0.0, 0.0102, 1.0])
    rep, act = [], []
    for k, frac in enumerate(np.linspace(0.0, 1.0, 48)):
        stamp = touch.epoch_ns + int(frac * touch.duration_ns)
        state = touch.reported_arm(psm, stamp, 10_000 + k)
        rep.append((invert(ecm_T_c) @ state.measured_cp @ tip)[:3])
        act.append((c_T_s(stamp) @ truth.s_T_psm(psm, stamp) @ tip)[:3])
    return kabsch_umeyama(np.array(rep), np.array(act))


def oracle_calibration(twin, robot: RobotSource, video: VideoSource, psms: tuple[str, ...]) -> TaskCalibration:  # type: ignore[no-untyped-def]
    """For demos without a rig: the twin's true intrinsics and hand-eye, a registration from its
    images, and the API correction a perfect touch session would give (Kabsch on true tips)."""
    truth = twin.evaluation()
    cams = (truth.stereo.left, truth.stereo.right)
    left, right, _ = register_now(video, twin.task, cams)
    ecm = _latest_ecm(robot)
    T_cor = {psm: oracle_api_correction(twin, psm) for psm in psms}
    return TaskCalibration(left.c_T_s, right.c_T_s, truth.ecm_T_lc, truth.ecm_T_rc, ecm.measured_cp, T_cor)  # type: ignore[arg-type]


def write_truth_rig(twin, path) -> Rig:  # type: ignore[no-untyped-def]
    """A rig folder holding the twin's true calibrations (to drive a robot-side pipeline, e.g. over ROS)."""
    truth = twin.evaluation()
    rig = Rig(path)
    src = f"the twin's ground truth (setup {twin.setup.name})"
    for eye, cam, X in (("left", truth.stereo.left, truth.ecm_T_lc), ("right", truth.stereo.right, truth.ecm_T_rc)):
        rig.save_camera(eye, cam, src, {"rms_px": 0.0})
        rig.save_hand_eye(eye, X, src, {"heldout_mm": 0.0, "heldout_deg": 0.0})
        for psm in twin.psm_names:
            rig.save_api_correction(psm, eye, oracle_api_correction(twin, psm, eye), src, {"heldout_mm": 0.0})
    rig.save_stereo(truth.stereo.lc_T_rc, src, {"rms_px": 0.0})
    return rig
