"""Live validation overlay: the *current* instruments drawn from live kinematics over the real ones.

Each PSM's reported pose goes through the same chain as a recording (eq. 1 with the session's
registration, hand-eye and API correction) and back into the cameras (eq. 3), so any calibration
error shows as a visible offset between the drawn and the real instrument. Two measurements:

* **touch check** (any robot): with the jaw tip resting on one of the task's fiducials, the
  distance from the kinematic tip (task frame) to the nearest fiducial, in mm, and between their
  projections in each eye, in px. :meth:`LiveValidator.touch_check` does it for the current sample
  (bind it to a pedal tap);
* **against truth** (the twin): :func:`validation_errors_against_truth` compares the drawn tip with
  where the twin's instrument really is, in mm and px, for every frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.chain import TaskCalibration
from dvstear.geometry.transforms import invert
from dvstear.kinematics.tools import InstrumentGeometry
from dvstear.playback.compositor import ghost_parts
from dvstear.playback.trajectory import PART_ORDER
from dvstear.render.ghost import GhostRenderer, GhostStyle
from dvstear.render.layer import composite_layer, composite_scratch
from dvstear.sources.base import ArmState

Array = NDArray[np.float64]
U8 = NDArray[np.uint8]

__all__ = ["VALIDATION_STYLE", "LiveValidator", "TouchCheck"]

#: magenta, faint: clearly not a ghost of the expert
VALIDATION_STYLE = GhostStyle(
    colors={"PSM1": (1.0, 0.3, 0.9), "PSM2": (1.0, 0.3, 0.9), "PSM3": (1.0, 0.5, 0.3)},
    opacity={"shaft": 0.2, "body": 0.35, "jaw_left": 0.45, "jaw_right": 0.45},
)


@dataclass(frozen=True)
class TouchCheck:
    psm: str
    fiducial: str
    task_mm: float
    px: dict[str, float]


class LiveValidator:
    """Draws the live instruments and measures their misalignment."""

    def __init__(
        self,
        calibration: TaskCalibration,
        cameras: tuple[CameraModel, CameraModel],
        geometries: dict[str, InstrumentGeometry],
        fiducials_s: dict[str, Array] | None = None,
        style: GhostStyle | None = None,
        ctx: object | None = None,
    ) -> None:
        self.calibration = calibration
        self._live = calibration.live()
        self.cameras = cameras
        self.geometries = geometries
        self.psms = tuple(geometries)
        self.fiducials = {k: np.asarray(v, dtype=np.float64) for k, v in (fiducials_s or {}).items()}
        self.renderer = GhostRenderer(cameras, ghost_parts(geometries), style=style or VALIDATION_STYLE, ctx=ctx)
        self._scratch = composite_scratch(max(c.width for c in cameras), max(c.height for c in cameras))

    def tip_psm(self, psm: str) -> Array:
        g = self.geometries[psm]
        return np.append(g.jaw_tip_psm, 1.0)

    def s_T_psm(self, psm: str, cart_T_ecm: Array, state: ArmState) -> Array | None:
        if not state.valid or state.measured_cp is None:
            return None
        return self._live.s_T_psm(psm, cart_T_ecm, state.measured_cp, state.joint_positions)

    def parts_s(self, cart_T_ecm: Array, states: dict[str, ArmState]) -> Array:
        out = np.full((4 * len(self.psms), 4, 4), np.nan)
        for k, psm in enumerate(self.psms):
            st = states.get(psm)
            if st is None or st.joint_positions is None:
                continue
            pose = self.s_T_psm(psm, cart_T_ecm, st)
            if pose is None:
                continue
            q = np.asarray(st.joint_positions, dtype=np.float64)
            parts = self.geometries[psm].part_poses(pose, float(q[4]), float(q[5]), max(float(st.jaw or 0.0), 0.0))
            out[4 * k : 4 * k + 4] = np.stack([parts[p] for p in PART_ORDER])
        return out

    def draw(self, left: U8, right: U8, cart_T_ecm: Array, states: dict[str, ArmState]) -> tuple[U8, U8]:
        """Draws the live instruments onto ``left`` and ``right`` in place."""
        parts = self.parts_s(cart_T_ecm, states)
        for eye, img in enumerate((left, right)):
            c_T_s = (self.calibration.lc_T_s if eye == 0 else self.calibration.rc_T_s)(cart_T_ecm)
            composite_layer(img, self.renderer.render(eye, c_T_s @ parts), self._scratch)
        return left, right

    def touch_check(self, psm: str, cart_T_ecm: Array, state: ArmState) -> TouchCheck | None:
        """Misalignment for a tip resting on a fiducial (the nearest one); None without fiducials or pose."""
        pose = self.s_T_psm(psm, cart_T_ecm, state)
        if pose is None or not self.fiducials:
            return None
        tip = (pose @ self.tip_psm(psm))[:3]
        name = min(self.fiducials, key=lambda k: float(np.linalg.norm(self.fiducials[k] - tip)))
        fid = self.fiducials[name]
        px = {}
        for eye, cam, c_T_s in (
            ("left", self.cameras[0], self.calibration.lc_T_s(cart_T_ecm)),
            ("right", self.cameras[1], self.calibration.rc_T_s(cart_T_ecm)),
        ):
            a = cam.project_from(c_T_s, tip[None])[0]
            b = cam.project_from(c_T_s, fid[None])[0]
            px[eye] = float(np.linalg.norm(a - b))
        return TouchCheck(psm, name, float(np.linalg.norm(tip - fid) * 1e3), px)

    def errors_against_truth(self, cart_T_ecm: Array, states: dict[str, ArmState], truth, stamp_ns: int):  # type: ignore[no-untyped-def]
        """Twin only: drawn tip vs the true tip, task frame (mm) and image (px per eye), per PSM."""
        out = {}
        for psm in self.psms:
            st = states.get(psm)
            if st is None:
                continue
            pose = self.s_T_psm(psm, cart_T_ecm, st)
            if pose is None:
                continue
            tip = self.tip_psm(psm)
            drawn_s = (pose @ tip)[:3]
            true_s = (truth.s_T_psm(psm, stamp_ns) @ tip)[:3]
            # where the drawn tip lies on the true task: through the estimated, then the true, camera pose
            drawn_true_s = (invert(truth.lc_T_s(stamp_ns)) @ self.calibration.lc_T_s(cart_T_ecm) @ [*drawn_s, 1.0])[:3]
            px = {}
            for eye, cam, est, true_T, tcam in (
                (
                    "left",
                    self.cameras[0],
                    self.calibration.lc_T_s(cart_T_ecm),
                    truth.lc_T_s(stamp_ns),
                    truth.stereo.left,
                ),
                (
                    "right",
                    self.cameras[1],
                    self.calibration.rc_T_s(cart_T_ecm),
                    truth.rc_T_s(stamp_ns),
                    truth.stereo.right,
                ),
            ):
                drawn = cam.project_from(est, drawn_s[None])[0]
                seen = tcam.project_from(true_T, true_s[None])[0]
                px[eye] = float(np.linalg.norm(drawn - seen))
            out[psm] = {"task_mm": float(np.linalg.norm(drawn_true_s - true_s) * 1e3), "px": px}
        return out

    def release(self) -> None:
        self.renderer.release()
