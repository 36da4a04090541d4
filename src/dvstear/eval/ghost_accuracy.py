"""How well the ghost sits where the expert was: errors against the twin's ground truth.

At each played frame (video stamp ``t``, recording time ``r``), in the *true* task frame:

* the ghost is drawn at ``lc_T_s_est(t) @ s_T_psm_rec(r)`` in the estimated left-camera frame
  (eq. 3 with the novice side's registration); the image it is drawn on was taken at ``c(t)``
  (``t`` minus the video's latency), when the true camera saw that point of the task at
  ``s_T_ghost = inv(lc_T_s_true(c(t))) @ lc_T_s_est(t) @ s_T_psm_rec(r)``;
* the expert's instrument really was at ``s_T_psm_true(r)`` (the expert twin's truth);
* tip error (mm) = distance between the jaw tips of the two; orientation error (deg) = angle of
  ``inv(R_true) @ R_ghost``; image error (px), per eye = where the ghost's tip is drawn (estimated
  camera model) against where the true tip would appear (true camera model).

The tip error splits in two (each a distance in mm, their vector sum is the tip error):

* the recording's part, ``s_T_psm_rec(r)`` against ``s_T_psm_true(r)``: what the expert side's
  calibration (its registration, hand-eye, API correction and ECM kinematics) got wrong;
* the playback's part, ``s_T_ghost`` against ``s_T_psm_rec(r)``: what the novice side's
  registration, hand-eye and ECM kinematics add where it is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.chain import TaskCalibration
from dvstear.geometry.transforms import invert, rotation_angle_between
from dvstear.playback.trajectory import GhostTrajectory
from dvstear.sim.twin import TwinTruth

Array = NDArray[np.float64]

__all__ = ["GhostErrors", "ghost_errors", "summary"]


@dataclass
class GhostErrors:
    """Per PSM: one row per played frame where the ghost was shown."""

    video_ns: dict[str, list[int]] = field(default_factory=dict)
    rec_ns: dict[str, list[int]] = field(default_factory=dict)
    tip_mm: dict[str, list[float]] = field(default_factory=dict)
    angle_deg: dict[str, list[float]] = field(default_factory=dict)
    px: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    ghost_tip_s: dict[str, list[Array]] = field(default_factory=dict)
    true_tip_s: dict[str, list[Array]] = field(default_factory=dict)
    recording_mm: dict[str, list[float]] = field(default_factory=dict)
    playback_mm: dict[str, list[float]] = field(default_factory=dict)
    #: left eye: where the ghost's tip is drawn minus where the true tip is seen (px vectors)
    px_left_vec: dict[str, list[Array]] = field(default_factory=dict)

    def jitter_px(self, psm: str) -> float:
        """RMS frame-to-frame change of the left eye's image error (px): 0 for an error that stays put
        (however large), large for a ghost that shakes about the instrument it should cover."""
        v = np.asarray(self.px_left_vec.get(psm, [])).reshape(-1, 2)
        if len(v) < 3:
            return float("nan")
        return float(np.sqrt(np.mean(np.sum(np.diff(v, axis=0) ** 2, axis=1))))

    def arrays(self, psm: str) -> dict[str, Array]:
        return {
            "tip_mm": np.asarray(self.tip_mm.get(psm, [])),
            "angle_deg": np.asarray(self.angle_deg.get(psm, [])),
            "px_left": np.asarray(self.px.get(psm, {}).get("left", [])),
            "px_right": np.asarray(self.px.get(psm, {}).get("right", [])),
            "ghost_tip_s": np.asarray(self.ghost_tip_s.get(psm, [])).reshape(-1, 3),
            "true_tip_s": np.asarray(self.true_tip_s.get(psm, [])).reshape(-1, 3),
            "recording_mm": np.asarray(self.recording_mm.get(psm, [])),
            "playback_mm": np.asarray(self.playback_mm.get(psm, [])),
            "rec_s": (np.asarray(self.rec_ns.get(psm, []), dtype=np.float64) - min(self.rec_ns.get(psm, [0]) or [0]))
            * 1e-9,
        }


def ghost_errors(
    trajectory: GhostTrajectory,
    calibration: TaskCalibration,
    cameras: tuple[CameraModel, CameraModel],
    expert_truth: TwinTruth,
    novice_truth: TwinTruth,
    frames: list[tuple[int, int, Array]],
    out: GhostErrors | None = None,
    views: list[tuple[Array, Array]] | None = None,
) -> GhostErrors:
    """Errors at ``frames`` = (video stamp, recording time, measured ``cart_T_ecm`` used for eq. 3);
    ``views``: per frame, the ``(lc_T_s, rc_T_s)`` the ghosts were drawn with when not eq. 3's (a
    :class:`~dvstear.registration.tracking.TaskTracker`)."""
    res = out or GhostErrors()
    for psm in trajectory.psms:
        geo = trajectory.tracks[psm].geometry
        tip_psm = np.append(geo.jaw_tip_psm, 1.0)
        for k, (video_ns, rec_ns, cart_T_ecm) in enumerate(frames):
            s_T_rec = trajectory.s_T_psm(psm, rec_ns)
            if s_T_rec is None:
                continue
            if views is not None:
                lc_T_s_est, rc_T_s_est = views[k]
            else:
                lc_T_s_est = calibration.lc_T_s(cart_T_ecm)
                rc_T_s_est = calibration.rc_T_s(cart_T_ecm)
            # the image stamped video_ns shows the scene as it was when it was taken (the video's latency)
            seen_ns = novice_truth.capture_ns(video_ns)
            lc_T_s_true = novice_truth.lc_T_s(seen_ns)
            rc_T_s_true = novice_truth.rc_T_s(seen_ns)
            s_T_ghost = invert(lc_T_s_true) @ lc_T_s_est @ s_T_rec
            s_T_true = expert_truth.s_T_psm(psm, rec_ns)
            g_tip, t_tip = (s_T_ghost @ tip_psm)[:3], (s_T_true @ tip_psm)[:3]
            res.video_ns.setdefault(psm, []).append(int(video_ns))
            res.rec_ns.setdefault(psm, []).append(int(rec_ns))
            res.tip_mm.setdefault(psm, []).append(float(np.linalg.norm(g_tip - t_tip) * 1e3))
            ang = rotation_angle_between(s_T_ghost[:3, :3], s_T_true[:3, :3])
            res.angle_deg.setdefault(psm, []).append(float(np.degrees(ang)))
            r_tip = (s_T_rec @ tip_psm)[:3]
            res.recording_mm.setdefault(psm, []).append(float(np.linalg.norm(r_tip - t_tip) * 1e3))
            res.playback_mm.setdefault(psm, []).append(float(np.linalg.norm(g_tip - r_tip) * 1e3))
            res.ghost_tip_s.setdefault(psm, []).append(g_tip)
            res.true_tip_s.setdefault(psm, []).append(t_tip)
            eyes = res.px.setdefault(psm, {"left": [], "right": []})
            for eye, cam_est, cam_true, est, true_ in (
                ("left", cameras[0], novice_truth.stereo.left, lc_T_s_est, lc_T_s_true),
                ("right", cameras[1], novice_truth.stereo.right, rc_T_s_est, rc_T_s_true),
            ):
                drawn = cam_est.project((est @ s_T_rec @ tip_psm)[:3][None])[0]
                seen = cam_true.project((true_ @ s_T_true @ tip_psm)[:3][None])[0]
                eyes[eye].append(float(np.linalg.norm(drawn - seen)))
                if eye == "left":
                    res.px_left_vec.setdefault(psm, []).append(drawn - seen)
    return res


def _stats(values: Array) -> dict[str, float]:
    if values.size == 0:
        return {"mean": float("nan"), "p95": float("nan"), "max": float("nan"), "n": 0}
    return {
        "mean": float(values.mean()),
        "p95": float(np.percentile(values, 95)),
        "max": float(values.max()),
        "n": int(values.size),
    }


def summary(errors: GhostErrors) -> dict[str, Any]:
    """``{"tip_error_mm": {psm: {mean, p95, max, n}}, "angle_error_deg": ..., "image_error_px": ...}``."""
    out: dict[str, Any] = {"tip_error_mm": {}, "angle_error_deg": {}, "image_error_px": {}, "tip_error_split_mm": {}}
    for psm in sorted(errors.tip_mm):
        a = errors.arrays(psm)
        out["tip_error_mm"][psm] = _stats(a["tip_mm"])
        # where the error comes from (module docstring): the expert side's or the novice side's
        out["tip_error_split_mm"][psm] = {"recording": _stats(a["recording_mm"]), "playback": _stats(a["playback_mm"])}
        out["angle_error_deg"][psm] = _stats(a["angle_deg"])
        both = np.concatenate([a["px_left"], a["px_right"]])
        out["image_error_px"][psm] = {**_stats(both), "left": _stats(a["px_left"]), "right": _stats(a["px_right"])}
    return out
