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

__all__ = ["oracle_calibration", "session_calibration"]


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


def oracle_calibration(twin, robot: RobotSource, video: VideoSource, psms: tuple[str, ...]) -> TaskCalibration:  # type: ignore[no-untyped-def]
    """For demos without a rig: the twin's true intrinsics and hand-eye, a registration from its
    images, and the API correction a perfect touch session would give (Kabsch on true tips)."""
    truth = twin.evaluation()
    cams = (truth.stereo.left, truth.stereo.right)
    left, right, _ = register_now(video, twin.task, cams)
    ecm = _latest_ecm(robot)
    T_cor = {}
    tip = np.array([0.0, 0.0, 0.0102, 1.0])
    for psm in psms:
        rep, act = [], []
        for k, frac in enumerate(np.linspace(0.0, 1.0, 24)):
            stamp = twin.epoch_ns + int(frac * twin.duration_ns)
            state = twin.reported_arm(psm, stamp, 10_000 + k)
            rep.append((invert(truth.ecm_T_lc) @ state.measured_cp @ tip)[:3])
            act.append((truth.lc_T_s(stamp) @ truth.s_T_psm(psm, stamp) @ tip)[:3])
        T_cor[psm] = kabsch_umeyama(np.array(rep), np.array(act))
    return TaskCalibration(left.c_T_s, right.c_T_s, truth.ecm_T_lc, truth.ecm_T_rc, ecm.measured_cp, T_cor)  # type: ignore[arg-type]
