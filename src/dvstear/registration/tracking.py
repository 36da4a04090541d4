"""Where the task is seen from now: from the ECM's kinematics (the paper's), from the live markers, or both.

``kinematic`` (paper eq. 3): the registration made once, carried along by the ECM's reported motion
since. It follows every move at once, but carries the registration's, the hand-eye's and the ECM
kinematics' errors, which grow with the motion.

``visual``: the task re-registered on every frame from the markers in view (both eyes' corners, one
pose: :func:`~dvstear.registration.scene.register_stereo` on one frame), gated against the filtered
pose (a jump beyond :attr:`TrackingConfig.gate_mm` / ``gate_deg`` is an outlier: a misread marker,
a marker half hidden by an instrument) and smoothed on SE(3) (positions linearly, rotations by
SLERP of sign-aligned quaternions, :attr:`TrackingConfig.alpha` per accepted frame). With too few
markers in view it holds the last pose: when the endoscope moves meanwhile, the ghost stays behind.

``fused``: the kinematic pose corrected by what the markers see, the correction on the task side,
``lc_T_s = kin(t) @ D``, with ``D = inv(kin(t)) @ measured(t)`` gated and filtered the same way. The
error of a registration lives in the task frame, so ``D`` is nearly constant while the ECM moves:
the kinematics carry the motion frame by frame, the markers take out the drift, and when
instruments hide the markers ``D`` holds, so the ghost neither jitters nor freezes.

Per frame the tracker says what it did (:attr:`TaskTracker.last`): ``measured``, ``rejected``
(outlier), ``held`` (too few markers).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from dvstear.camera.model import CameraModel
from dvstear.chain import TaskCalibration
from dvstear.errors import DvstearError
from dvstear.geometry.transforms import invert
from dvstear.registration.aruco import Detection, MarkerDetector, RegistrationError
from dvstear.registration.scene import register_stereo
from dvstear.tasks.definition import TaskDefinition

Array = NDArray[np.float64]

__all__ = ["ECM_TRACKING", "TaskTracker", "TrackingConfig", "blend_pose"]

ECM_TRACKING = ("kinematic", "visual", "fused")


@dataclass(frozen=True)
class TrackingConfig:
    #: markers of the task needed in one frame (both eyes together) for a measurement
    min_markers: int = 2
    #: a measurement this far from the filtered pose is an outlier (mm, deg) ...
    gate_mm: float = 6.0
    gate_deg: float = 4.0
    #: ... unless this many in a row agree with each other: then the filter starts again from them
    reacquire: int = 5
    #: weight of an accepted measurement (exponential smoothing per frame)
    alpha: float = 0.25
    #: a frame's fit must be this good (px RMS) to count
    max_rms_px: float = 2.0

    @staticmethod
    def for_mode(mode: str) -> TrackingConfig:
        """The defaults measured on the twin (BENCHMARKS.md, "Visual ECM tracking"): ``visual`` must
        follow the endoscope's moves from the markers alone (a wide gate, a light filter); ``fused``
        filters a correction that barely changes (a tight gate, about 12 frames of memory), since
        one frame's pose from a few markers is noisier than the kinematics frame to frame."""
        if mode == "visual":
            return TrackingConfig(gate_mm=25.0, gate_deg=17.0, alpha=0.8)
        return TrackingConfig(alpha=0.08)


def blend_pose(a: Array, b: Array, w: float) -> Array:
    """``a`` moved a fraction ``w`` toward ``b``: position linearly, rotation by SLERP (the shorter way)."""
    rots = Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]]))
    out = np.eye(4)
    out[:3, :3] = Slerp([0.0, 1.0], rots)(float(w)).as_matrix()
    out[:3, 3] = (1.0 - w) * a[:3, 3] + w * b[:3, 3]
    return out


def _apart(a: Array, b: Array) -> tuple[float, float]:
    d = invert(a) @ b
    return float(np.linalg.norm(a[:3, :3] @ d[:3, 3]) * 1e3), float(
        np.degrees(Rotation.from_matrix(d[:3, :3]).magnitude())
    )


@dataclass
class TrackerStats:
    frames: int = 0
    measured: int = 0
    rejected: int = 0
    held: int = 0
    reacquired: int = 0
    markers: list[int] = field(default_factory=list)

    def summary(self) -> dict[str, float]:
        n = max(self.frames, 1)
        return {
            "frames": self.frames,
            "measured_fraction": self.measured / n,
            "rejected_fraction": self.rejected / n,
            "held_fraction": self.held / n,
            "reacquired": self.reacquired,
            "markers_mean": float(np.mean(self.markers)) if self.markers else 0.0,
        }


class TaskTracker:
    """``lc_T_s`` / ``rc_T_s`` for each frame, by ``mode`` (module docstring)."""

    def __init__(
        self,
        calibration: TaskCalibration,
        cameras: tuple[CameraModel, CameraModel],
        task: TaskDefinition,
        mode: str = "kinematic",
        config: TrackingConfig | None = None,
    ) -> None:
        if mode not in ECM_TRACKING:
            raise DvstearError(f"unknown --ecm-tracking {mode!r} (one of {', '.join(ECM_TRACKING)})")
        self.calibration, self.cameras, self.task, self.mode = calibration, cameras, task, mode
        self.config = config or TrackingConfig.for_mode(mode)
        self.rc_T_lc = invert(calibration.ecm_T_rc) @ calibration.ecm_T_lc
        self.detector = MarkerDetector(task.aruco_dictionary) if mode != "kinematic" else None
        self.state: Array | None = None  # visual: the filtered lc_T_s; fused: the filtered correction D
        self._streak: list[Array] = []
        self.lc: Array | None = None
        self.last = "kinematic"
        self.stats = TrackerStats()

    def measure(self, left: NDArray[np.uint8], right: NDArray[np.uint8]) -> Array | None:
        """The task's pose in the left camera from this frame's markers alone; None with too few."""
        assert self.detector is not None
        dets: list[Detection] = [self.detector.detect(left), self.detector.detect(right)]
        ids = {int(i) for d in dets for i in d.ids if int(i) in self.task.markers}
        self.stats.markers.append(len(ids))
        if len(ids) < self.config.min_markers:
            return None
        try:
            res, _ = register_stereo(
                [dets[0]],
                [dets[1]],
                self.task,
                self.cameras,
                invert(self.rc_T_lc),
                n_detect=self.config.min_markers,
                max_rms_px=self.config.max_rms_px,
            )
        except RegistrationError:
            return None
        return np.asarray(res.c_T_s, dtype=np.float64)

    def update(self, left: NDArray[np.uint8], right: NDArray[np.uint8], cart_T_ecm: Array) -> Array:
        """This frame's ``lc_T_s`` (also kept for :meth:`views`); ``left``/``right`` before any drawing."""
        self.stats.frames += 1
        kin = self.calibration.lc_T_s(cart_T_ecm)
        if self.mode == "kinematic":
            self.lc, self.last = kin, "kinematic"
            return kin
        meas = self.measure(left, right)
        if meas is None:
            self.stats.held += 1
            self.last = "held"
        else:
            sample = meas if self.mode == "visual" else invert(kin) @ meas
            self._filter(sample, kin)
        if self.state is None:  # nothing seen yet: the kinematics (the registration) meanwhile
            self.lc = kin
        else:
            self.lc = self.state if self.mode == "visual" else kin @ self.state
        return self.lc

    def _filter(self, sample: Array, kin: Array) -> None:
        cfg = self.config
        if self.state is None:
            self.state, self.last = sample, "measured"
            self.stats.measured += 1
            return
        # compare in the camera frame whatever is filtered (mm and degrees the operator would see)
        now = self.state if self.mode == "visual" else kin @ self.state
        seen = sample if self.mode == "visual" else kin @ sample
        mm, deg = _apart(now, seen)
        if mm <= cfg.gate_mm and deg <= cfg.gate_deg:
            self.state = blend_pose(self.state, sample, cfg.alpha)
            self._streak.clear()
            self.last = "measured"
            self.stats.measured += 1
            return
        self.stats.rejected += 1
        self.last = "rejected"
        # a run of agreeing outliers is the truth having moved (visual: the endoscope moved): follow it
        if self._streak:
            s_mm, s_deg = _apart(self._streak[-1], sample)
            if s_mm > cfg.gate_mm or s_deg > cfg.gate_deg:
                self._streak.clear()
        self._streak.append(sample)
        if len(self._streak) >= cfg.reacquire:
            self.state = self._streak[-1]
            self._streak.clear()
            self.stats.reacquired += 1

    def views(self, cart_T_ecm: Array) -> tuple[Array, Array]:
        """(lc_T_s, rc_T_s) of the last :meth:`update` (the kinematic ones before any)."""
        if self.mode == "kinematic" or self.lc is None:  # eq. 3 as the paper has it, each eye its own
            return self.calibration.lc_T_s(cart_T_ecm), self.calibration.rc_T_s(cart_T_ecm)
        return self.lc, self.rc_T_lc @ self.lc
