"""The spread of a consensus demonstration, drawn as a translucent tube along the ghost's tip path.

A consensus recording (``dvstear consensus``) carries, per sample, how far the demonstrations it
averages were from their mean (``/PSMx/consensus_spread``: position mm, rotation deg, jaw rad).
Around the current recording time (``behind_s`` back, ``ahead_s`` on) the mean jaw tip's path is
drawn in each eye as a tube whose radius is that position spread: where the experts agreed the
tube is thin, where they did it differently it is wide, so the novice sees how closely the ghost
needs following there. The tube is drawn in image space (each short piece a thick translucent
segment whose width is the projected diameter at its depth); the ghost's own renderer draws rigid
meshes only, and a translucent tube needs no depth test against them.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.errors import DvstearError
from dvstear.geometry.transforms import transform_points
from dvstear.playback.trajectory import GhostTrajectory
from dvstear.recording.reader import Recording

Array = NDArray[np.float64]

__all__ = ["SpreadTube"]

TUBE_RGB = {"PSM1": (120, 230, 140), "PSM2": (240, 200, 120), "PSM3": (130, 190, 255)}


class SpreadTube:
    """The consensus spread of each PSM of ``recording`` around ``trajectory``'s tip path."""

    def __init__(
        self,
        recording: Recording,
        trajectory: GhostTrajectory,
        behind_s: float = 0.5,
        ahead_s: float = 2.0,
        step_s: float = 0.05,
        opacity: float = 0.3,
        min_radius_mm: float = 0.5,
    ) -> None:
        self.spread: dict[str, tuple[NDArray[np.int64], Array]] = {}
        for psm in trajectory.psms:
            topic = f"/{psm}/consensus_spread"
            if topic in recording.joints and len(recording.joints[topic]):
                self.spread[psm] = (recording.stamps[topic], recording.joints[topic][:, 0] * 1e-3)
        if not self.spread:
            raise DvstearError(
                f"{recording.path} has no /PSMx/consensus_spread: the spread tube needs a consensus recording "
                "(dvstear consensus)"
            )
        self.trajectory = trajectory
        self.behind_ns, self.ahead_ns, self.step_ns = int(behind_s * 1e9), int(ahead_s * 1e9), int(step_s * 1e9)
        self.opacity, self.min_radius_m = float(opacity), min_radius_mm * 1e-3
        self.tip_psm = {}
        for psm in self.spread:
            geo = trajectory.tracks[psm].geometry
            self.tip_psm[psm] = np.append(geo.jaw_tip_psm, 1.0)

    def path(self, psm: str, rec_ns: int) -> tuple[Array, Array]:
        """The tip path (N, 3) in the task frame and its radius (N,) m around ``rec_ns``."""
        tr = self.trajectory
        ts = np.arange(rec_ns - self.behind_ns, rec_ns + self.ahead_ns + 1, self.step_ns, dtype=np.int64)
        ts = ts[[tr.valid(psm, int(t)) for t in ts]]
        if ts.size < 2:
            return np.zeros((0, 3)), np.zeros(0)
        tips = (tr.tracks[psm].poses.at(ts) @ self.tip_psm[psm])[:, :3]
        st, r = self.spread[psm]
        radius = np.maximum(np.interp(ts.astype(np.float64), st.astype(np.float64), r), self.min_radius_m)
        return tips, radius

    def draw(
        self, images: Any, views: tuple[Array, Array], cameras: tuple[CameraModel, CameraModel], rec_ns: int
    ) -> None:
        """The tubes onto both eyes (in place), ``views`` the eyes' ``c_T_s`` of this frame."""
        for img, c_T_s, cam in zip(images, views, cameras, strict=True):
            layer = img.copy()
            drawn = False
            for psm in self.spread:
                tips, radius = self.path(psm, rec_ns)
                if len(tips) < 2:
                    continue
                p_c = transform_points(c_T_s, tips)
                ok = p_c[:, 2] > 1e-3
                if ok.sum() < 2:
                    continue
                px = cam.project(p_c[ok])
                width = 2.0 * radius[ok] * cam.fx / p_c[ok, 2]
                colour = TUBE_RGB.get(psm, (220, 220, 220))
                for k in range(len(px) - 1):
                    a, b = px[k], px[k + 1]
                    if not (np.isfinite(a).all() and np.isfinite(b).all()):
                        continue
                    w = max(1, round(float(0.5 * (width[k] + width[k + 1]))))
                    cv2.line(layer, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), colour, w, cv2.LINE_AA)
                drawn = True
            if drawn:
                cv2.addWeighted(layer, self.opacity, img, 1.0 - self.opacity, 0.0, dst=img)
