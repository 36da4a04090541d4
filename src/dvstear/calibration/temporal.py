"""Temporal calibration: how late the video's stamps are against the kinematics.

A dVRK's video is stamped after the camera has exposed and read out the frame, and its path
through capture cards and ROS adds more (62 ms photon to photon on a da Vinci S, 147 ms through
CPU memory: Kibsgaard and Kraus 2017); the kinematics are stamped when the arm is read. With the
endoscope still this does not matter; when it moves, eq. 3 with the ECM pose of the frame's stamp
puts the ghost where the camera is going to be, not where it was. The dVRK's ``video_latency``
tool measures it but does not subtract it.

Here it is estimated from what the system already has: the operator moves the endoscope with the
task's markers in view; each frame is registered (Algorithm 1 on that frame), and the camera's
motion seen in the images is compared with the motion the ECM kinematics report through the
hand-eye, for candidate latencies. The latency is the one where they agree best (least squares on
the rotation between the two, scanned then refined with scipy's bounded scalar minimiser). Only
rotation is used: it does not depend on the task's scale and is seen most sharply.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from dvstear.calibration.intrinsics import CalibrationError
from dvstear.geometry.interpolation import PoseSeries

Array = NDArray[np.float64]

__all__ = ["LatencyEstimate", "estimate_video_latency"]


@dataclass(frozen=True)
class LatencyEstimate:
    latency_ns: int
    #: RMS disagreement of the camera rotations at the estimate and with no latency (deg)
    rms_deg: float
    rms_deg_at_zero: float
    frames: int
    motion_deg: float  # the largest camera rotation among the frames (how well it was excited)
    search_ms: tuple[float, float] = (-100.0, 400.0)  # the latencies scanned


def estimate_video_latency(
    frame_stamps_ns: ArrayLike,
    c_T_s: ArrayLike,
    ecm: PoseSeries,
    ecm_T_c: ArrayLike,
    search_ms: tuple[float, float] = (-100.0, 400.0),
    min_motion_deg: float = 5.0,
    on_scan: Callable[[float, float], None] | None = None,
) -> LatencyEstimate:
    """The video latency from per-frame registrations ``c_T_s`` (N, 4, 4) stamped ``frame_stamps_ns``,
    the reported ECM poses ``ecm`` and the camera's hand-eye ``ecm_T_c``.

    For a latency ``L`` the camera frame ``k`` was at ``cart_T_ecm(t_k - L) @ ecm_T_c``; with the
    task still, ``cart_T_s = cart_T_c(k) @ c_T_s(k)`` is the same for every frame, and its rotation's
    spread over the frames is what ``L`` minimises.
    """
    t = np.asarray(frame_stamps_ns, dtype=np.int64)
    seen = np.asarray(c_T_s, dtype=np.float64).reshape(-1, 4, 4)
    ecm_T_c = np.asarray(ecm_T_c, dtype=np.float64)
    if len(t) != len(seen) or len(t) < 5:
        raise CalibrationError(f"need at least 5 registered frames with stamps, got {len(seen)}")
    rel = Rotation.from_matrix(seen[:, :3, :3]).inv() * Rotation.from_matrix(seen[0, :3, :3])
    motion = float(np.degrees(rel.magnitude().max()))
    if motion < min_motion_deg:
        raise CalibrationError(
            f"the endoscope turned by only {motion:.1f} deg during the frames; move it by at least "
            f"{min_motion_deg:.0f} deg (camera pedal, a steady sweep) with the markers in view"
        )

    def spread(latency_ms: float) -> float:
        cart_T_c = ecm.at(t - round(latency_ms * 1e6), extrapolate="clamp") @ ecm_T_c
        R = Rotation.from_matrix((cart_T_c @ seen)[:, :3, :3])
        mean = R.mean()
        value = float(np.sqrt(np.mean((R * mean.inv()).magnitude() ** 2)))
        if on_scan is not None:
            on_scan(latency_ms, float(np.degrees(value)))
        return value

    grid = np.arange(search_ms[0], search_ms[1] + 1e-9, 5.0)
    values = np.array([spread(v) for v in grid])
    k = int(np.argmin(values))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    best = minimize_scalar(spread, bounds=(lo, hi), method="bounded", options={"xatol": 0.2})
    latency_ms = float(best.x)
    return LatencyEstimate(
        round(latency_ms * 1e6),
        float(np.degrees(spread(latency_ms))),
        float(np.degrees(spread(0.0))),
        len(t),
        motion,
        (float(search_ms[0]), float(search_ms[1])),
    )


def frame_registrations(frames, task, camera, detector) -> tuple[Array, Array]:  # type: ignore[no-untyped-def]
    """(stamps, c_T_s) of every frame where the task registers on that frame alone (left camera)."""
    from dvstear.registration.aruco import RegistrationError
    from dvstear.registration.scene import register_scene

    stamps, poses = [], []
    for frame in frames:
        try:
            reg = register_scene([detector.detect(frame.left)], task, camera, n_detect=4)
        except RegistrationError:
            continue
        stamps.append(frame.stamp_ns)
        poses.append(reg.c_T_s)
    return np.asarray(stamps, dtype=np.int64), (np.stack(poses) if poses else np.zeros((0, 4, 4)))
