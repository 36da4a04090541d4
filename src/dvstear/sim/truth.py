"""The twin's ground truth as documents (``truth.json`` beside snapshots and calibration images).

Everything a person or a test needs to check an estimate made from the images: the cameras, the
transforms of eq. 1 and 3 at that moment, each PSM's true and reported pose, and the true marker
corners in pixels. Metres, radians, 4x4 row-major matrices ``a_T_b``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dvstear.camera.model import CameraModel, StereoCamera
from dvstear.geometry.transforms import invert
from dvstear.sim.twin import DVRKTwin
from dvstear.tasks.definition import TaskDefinition

__all__ = ["calibration_truth", "cameras_doc", "snapshot_truth"]


def cameras_doc(cams: dict[str, CameraModel]) -> dict[str, Any]:
    return {
        eye: {"width": c.width, "height": c.height, "K": c.K.tolist(), "D": c.D.tolist()} for eye, c in cams.items()
    }


def snapshot_truth(twin: DVRKTwin, stamp_ns: int, cams: dict[str, CameraModel]) -> dict[str, Any]:
    """The truth of the twin at ``stamp_ns`` for images taken with ``cams`` (``left``, ``right``)."""
    task = twin.task
    assert isinstance(task, TaskDefinition)
    truth = twin.evaluation()
    eye_T_s = {"left": truth.lc_T_s(stamp_ns), "right": truth.rc_T_s(stamp_ns)}
    markers = {
        eye: {
            str(mid): cams[eye].project_from(eye_T_s[eye], m.corners_s).tolist()
            for mid, m in twin.physical_task.markers.items()
        }
        for eye in cams
    }
    psms = {}
    for name in twin.psm_names:
        q, jaw = truth.psm_joints(name, stamp_ns)
        reported = twin.reported_arm(name, stamp_ns, 0).measured_cp
        psms[name] = {
            "s_T_psm": truth.s_T_psm(name, stamp_ns).tolist(),
            "ecm_T_psm_true": truth.ecm_T_psm(name, stamp_ns).tolist(),
            "ecm_T_psm_reported": None if reported is None else np.asarray(reported).tolist(),
            "joints": q.tolist(),
            "jaw": jaw,
        }
    return {
        "task": task.name,
        "setup": twin.setup.name,
        "seed": twin.seed,
        "performer": twin.performer.name,
        "time_s": (stamp_ns - twin.epoch_ns) * 1e-9,
        "stamp_ns": int(stamp_ns),
        "cameras": cameras_doc(cams),
        "cart_T_s": truth.cart_T_s.tolist(),
        "cart_T_ecm": truth.cart_T_ecm(stamp_ns).tolist(),
        "ecm_T_lc": truth.ecm_T_lc.tolist(),
        "ecm_T_rc": truth.ecm_T_rc.tolist(),
        "lc_T_s": eye_T_s["left"].tolist(),
        "rc_T_s": eye_T_s["right"].tolist(),
        "lc_T_rc": (invert(truth.ecm_T_lc) @ truth.ecm_T_rc).tolist(),
        "psms": psms,
        "marker_corners_px": markers,
    }


def calibration_truth(
    stereo: StereoCamera, board: tuple[int, int, float], lc_T_board: list[np.ndarray]
) -> dict[str, Any]:
    """The truth of rendered calibration views: the cameras, ``lc_T_rc`` and the board's pose in each view."""
    columns, rows, square_m = board
    return {
        "board": {"columns": columns, "rows": rows, "square_m": square_m},
        "cameras": cameras_doc({"left": stereo.left, "right": stereo.right}),
        "lc_T_rc": stereo.lc_T_rc.tolist(),
        "lc_T_board": [np.asarray(T).tolist() for T in lc_T_board],
    }
