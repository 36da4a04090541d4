"""The calibration of a session: eq. 1's constants for the task as it is now.

:func:`calibrate_session` is the one place that decides how: with a rig, the task registered now
(both eyes; stereo when the rig has a stereo calibration) and combined with the rig's hand-eye and
API corrections carried to the ECM pose now; without one, the twin's oracle (its true calibration,
supplied by the twin's backend as ``Sources.oracle``, marked as such). Record, play, the study's
trials and the app all calibrate through it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dvstear.calibration.collect import register_now
from dvstear.calibration.rig import Rig
from dvstear.camera.model import CameraModel
from dvstear.chain import TaskCalibration
from dvstear.errors import DvstearError
from dvstear.registration.scene import RegistrationResult
from dvstear.sources.base import ArmState, RobotSource, SourceError, VideoSource
from dvstear.sources.bundle import Sources
from dvstear.tasks.definition import TaskDefinition

__all__ = [
    "SessionCalibration",
    "SessionRegistration",
    "calibrate_session",
    "latest_ecm",
    "session_calibration",
    "session_registration",
]


def latest_ecm(robot: RobotSource, tries: int = 50, wait_s: float = 10.0) -> ArmState:
    """The newest valid ECM sample, reading the source for at least ``tries`` short waits and
    ``wait_s`` seconds (a ROS subscription just made can take seconds to connect on a busy machine)."""
    deadline = time.monotonic() + wait_s
    n = 0
    while True:
        robot.read(timeout_s=0.05)
        ecm = robot.latest("ECM")
        if ecm is not None and ecm.measured_cp is not None:
            return ecm
        n += 1
        if n >= tries and time.monotonic() >= deadline:
            raise SourceError(f"no valid /ECM/measured_cp from the robot in {wait_s:g} s; is the console running?")


@dataclass(frozen=True)
class SessionRegistration:
    """The task registered now, combined with the rig: eq. 1's constants and how the registration went."""

    calibration: TaskCalibration
    c_T_ck_right: dict[str, np.ndarray]
    left: RegistrationResult
    right: RegistrationResult
    stamp_ns: int  # the last frame registered
    stereo: bool


def session_registration(
    rig: Rig,
    robot: RobotSource,
    video: VideoSource,
    task: TaskDefinition,
    psms: tuple[str, ...],
    tools: dict[str, str] | None = None,
    model: str | None = None,
    stereo: bool = True,
    other_robot: bool = False,
) -> SessionRegistration:
    """:func:`session_calibration` with the registrations themselves (markers, inliers, reprojection
    error): what the operator app shows."""
    from dvstear.calibration.kinematic_correction import rig_corrections_at

    # a rig of another robot (its arms' serials) or other instruments is refused before anything is used
    rig.check_robot(robot.serials, tools, other_robot)

    cams = (rig.camera("left"), rig.camera("right"))
    task = rig.as_built(task)  # the markers where the rig's survey found them, when it has one
    use_stereo = stereo and rig.has_stereo()
    left, right, stamp = register_now(video, task, cams, lc_T_rc=rig.stereo_or_none() if use_stereo else None)
    ecm = latest_ecm(robot)
    assert ecm.measured_cp is not None
    tool_of = {p: (tools or {}).get(p, "LARGE_NEEDLE_DRIVER:420006[1]") for p in psms}
    T_left, T_right, joints, models = rig_corrections_at(rig, psms, tool_of, ecm.measured_cp, model)
    cal = TaskCalibration(
        left.c_T_s,
        right.c_T_s,
        rig.ecm_T_c("left"),
        rig.ecm_T_c("right"),
        ecm.measured_cp,
        T_left,
        joints,
        models={p: str(m) for p, m in models.items()},
        accepted_implausible=rig.accepted_implausible(),
    )
    return SessionRegistration(cal, T_right, left, right, stamp, use_stereo)


def session_calibration(
    rig: Rig,
    robot: RobotSource,
    video: VideoSource,
    task: TaskDefinition,
    psms: tuple[str, ...],
    tools: dict[str, str] | None = None,
    model: str | None = None,
    stereo: bool = True,
    other_robot: bool = False,
) -> tuple[TaskCalibration, dict[str, np.ndarray]]:
    """Register the task now and combine it with the rig's calibrations.

    The registration is stereo (one pose from both eyes, :func:`~dvstear.registration.scene.register_stereo`)
    when the rig has a stereo calibration and ``stereo``, else Algorithm 1 per eye; against the
    rig's survey of the task's markers when it has one (:meth:`~dvstear.calibration.rig.Rig.as_built`).

    The rig's API corrections (``model``: ``rigid``, ``pose`` or the rig's choice) are carried from
    the ECM pose of their touches to the ECM pose now. Returns the calibration (left-camera chain,
    as recorded) and the right-eye ``c_T_ck`` per PSM. A PSM without an API correction in the rig
    gets the identity (and a warning). A rig made on another robot (:meth:`~dvstear.calibration.rig.Rig.check_robot`)
    is refused unless ``other_robot``.
    """
    reg = session_registration(rig, robot, video, task, psms, tools, model, stereo, other_robot)
    return reg.calibration, reg.c_T_ck_right


@dataclass(frozen=True)
class SessionCalibration:
    """A session's calibration: eq. 1's constants, the right eye's corrections, the intrinsics it
    registered with, and whether it is the twin's oracle (no figure about calibration may come from it)."""

    calibration: TaskCalibration
    c_T_ck_right: dict[str, np.ndarray] | None
    cameras: tuple[CameraModel, CameraModel]
    oracle: bool
    #: the registration itself (markers, inliers, reprojection error): a rig's session only
    registration: SessionRegistration | None = None


def calibrate_session(
    sources: Sources,
    rig: Rig | None,
    *,
    robot: RobotSource | None = None,
    video: VideoSource | None = None,
    model: str | None = None,
    stereo: bool = True,
    other_robot: bool = False,
) -> SessionCalibration:
    """The session's calibration from ``rig`` (:func:`session_registration`), or without one the
    twin's oracle (``sources.oracle``; any other source needs a rig). ``robot``/``video``: a branch
    of the sources' streams to read instead of theirs (the app's)."""
    robot = robot or sources.robot
    video = video or sources.require_video()
    task = sources.task
    if task is None:
        raise DvstearError("no task is set up: the session's calibration registers one (--task)")
    if rig is not None:
        reg = session_registration(
            rig, robot, video, task, sources.psms, sources.tools, model, stereo, other_robot=other_robot
        )
        return SessionCalibration(
            reg.calibration, reg.c_T_ck_right, (rig.camera("left"), rig.camera("right")), False, reg
        )
    if sources.oracle is None:
        raise DvstearError(
            f"--source {sources.kind} needs a rig (its cameras, hand-eye and API correction): give --rig DIR; "
            "the true calibration (--oracle) is the twin's only"
        )
    cal = sources.oracle(robot, video, sources.psms)
    return SessionCalibration(cal, None, video.cameras, True)
