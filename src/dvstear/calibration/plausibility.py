"""What a dVRK can produce: every calibration estimate is held against the physics before it is written.

A verdict (:class:`~dvstear.calibration.workflow.Verdict`) says whether a calibration is *good*
(redo it when it is not). This module says whether it is *possible*: an estimate no dVRK could
produce (a 42 mm stereo baseline, a hand-eye half a metre from the scope's tip, a 500 mm residual)
is not a bad calibration but a misread input, and is refused (:class:`ImplausibleError`, exit code
2 in the CLI), with the likeliest causes named, unless the caller accepts it explicitly
(``--accept-implausible``; the rig then records that it was accepted).

The limits (:data:`LIMITS`) are ceilings from the hardware, generous on purpose: they never refuse a
calibration of a working system, only what cannot be one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from dvstear.errors import DvstearError
from dvstear.geometry.transforms import transform_points

__all__ = [
    "LIMITS",
    "ImplausibleError",
    "Plausibility",
    "hand_eye",
    "intrinsics",
    "latency",
    "refuse",
    "refuse_registration",
    "registration",
    "rigid_correction",
    "stereo",
    "survey",
]

#: Ceilings from the hardware (metres, pixels, degrees).
LIMITS: dict[str, Any] = {
    # dVRK endoscopes: the Classic's and the Si's stereo cameras sit about 5 mm apart (Si HD 8.5 mm
    # scope, Classic 12 mm); 2-10 mm covers every scope the dVRK drives
    "stereo_baseline_m": (0.002, 0.010),
    # the two eyes of one scope look the same way: a few degrees at most between their axes
    "stereo_rotation_deg": 10.0,
    # a focal length that gives a horizontal field of view of 20-120 degrees (endoscopes: 60-90)
    "fov_deg": (20.0, 120.0),
    # the principal point within a quarter of the image of its centre
    "principal_offset_frac": 0.25,
    # reprojection error of a board calibration that found its corners at all
    "intrinsics_rms_px": 3.0,
    # the camera sits at the scope's tip: the hand-eye translation within 5 cm of the ECM tip frame
    "hand_eye_translation_m": 0.05,
    # A X = X B residual: the paper's worst held-out figure is 12 mm; 50 mm is no calibration (an
    # AR tag seen from 1.5 m by a room camera leaves about 35 mm: the real camodocal pairs)
    "hand_eye_rms_mm": 50.0,
    # the rigid API correction: the setup joints' errors are a ~50 mm cube; 150 mm / 20 deg is not them
    "api_translation_m": 0.15,
    "api_rotation_deg": 20.0,
    # a rigid fit of touches that leaves more than this is not touches of the same points
    "api_fit_rms_mm": 15.0,
    # held-out touches after the correction: a robot whose rigid correction misses its own fiducials
    # by more than this has not been corrected (the paper's uncorrected error is 4-12 mm)
    "api_heldout_mm": 25.0,
    # the task in view: the endoscopes' working distance is 2-15 cm; nothing is seen in focus
    # nearer than 1 cm, and the ECM's reach puts nothing farther than 40 cm
    "registration_distance_m": (0.01, 0.40),
    # video latency, kinematics as the clock: 62 ms photon to photon on a da Vinci S, 147 ms through
    # CPU memory (Kibsgaard and Kraus 2017); a frame cannot be stamped before it was exposed (a few ms
    # of clock jitter aside), and a pipeline half a second late is not one a console can be used with
    "video_latency_ms": (-20.0, 500.0),
    # a marker survey: markers glued a few tenths of a mm off (a marker 10 mm off its place is another
    # task), printed at the printer's scale (a few per mille; 5 % is another print), corners found
    "survey_moved_mm": 10.0,
    "survey_scale": (0.95, 1.05),
    "survey_rms_px": 3.0,
}


class ImplausibleError(DvstearError):
    """An estimate no dVRK could produce: refused, nothing written (the CLI exits with 2)."""

    exit_code = 2


@dataclass
class Plausibility:
    """What is impossible about an estimate (empty: nothing), and the likeliest causes."""

    what: str
    problems: list[str] = field(default_factory=list)
    causes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def message(self, stored: bool = True) -> str:
        """What is wrong and its likeliest causes; ``stored``: an estimate the rig would have stored
        (the message says that nothing was written, and how to write it anyway)."""
        text = f"{self.what}: no dVRK gives this: " + "; ".join(self.problems)
        if self.causes:
            text += ". Likely: " + "; ".join(dict.fromkeys(self.causes))
        if stored:
            return text + ". Nothing was written (--accept-implausible writes it anyway, marked as such)"
        return text + ". Not used"

    def record(self) -> dict[str, Any]:
        """What a rig stores of an accepted implausible estimate."""
        return {"implausible": list(self.problems), "accepted_implausible": True} if self.problems else {}


def refuse(p: Plausibility, accept: bool = False) -> dict[str, Any]:
    """Raise :class:`ImplausibleError` for an implausible estimate unless ``accept``; returns what the
    rig records (``{}`` for a plausible one)."""
    if p.ok:
        return {}
    if not accept:
        raise ImplausibleError(p.message())
    return p.record()


def stereo(lc_T_rc: ArrayLike, square_m: float | None = None) -> Plausibility:
    """The stereo pose of the two eyes: baseline and relative rotation."""
    T = np.asarray(lc_T_rc, dtype=np.float64)
    p = Plausibility("stereo calibration")
    base = float(np.linalg.norm(T[:3, 3]))
    lo, hi = LIMITS["stereo_baseline_m"]
    if not lo <= base <= hi:
        p.problems.append(
            f"a stereo baseline of {base * 1e3:.1f} mm (dVRK endoscopes: {lo * 1e3:.0f}-{hi * 1e3:.0f} mm)"
        )
        if square_m is not None:
            real = square_m * 0.005 / base
            p.causes.append(
                f"the board's square size: --square {square_m:g} m gives {base * 1e3:.1f} mm; a ~5 mm baseline "
                f"means squares of about {real * 1e3:.1f} mm"
            )
        else:
            p.causes.append("the board's square size (--square) in other units than the board's")
    if base > 0 and T[0, 3] < -0.5 * base:  # lc_T_rc: the right camera's origin, in the left's frame
        p.problems.append("the right camera is to the left of the left one")
        p.causes.append("the left and right images swapped")
    angle = float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    if angle > LIMITS["stereo_rotation_deg"]:
        p.problems.append(f"the eyes {angle:.1f} deg apart (one scope: under {LIMITS['stereo_rotation_deg']:g} deg)")
        p.causes.append("images of two different cameras paired, or pairs out of order")
    return p


def intrinsics(name: str, K: ArrayLike, size: tuple[int, int], rms_px: float) -> Plausibility:
    """One camera's intrinsics: field of view, principal point, reprojection error."""
    k = np.asarray(K, dtype=np.float64)
    w, h = size
    p = Plausibility(f"{name} camera intrinsics")
    fov = float(np.degrees(2.0 * np.arctan(w / (2.0 * k[0, 0])))) if k[0, 0] > 0 else float("nan")
    lo, hi = LIMITS["fov_deg"]
    if not lo <= fov <= hi:
        p.problems.append(
            f"a horizontal field of view of {fov:.0f} deg (fx {k[0, 0]:.0f} px on {w} px; endoscopes 60-90)"
        )
        p.causes.append("images of another resolution than the calibration's, or a board too far to see its corners")
    off = max(abs(k[0, 2] - w / 2) / w, abs(k[1, 2] - h / 2) / h)
    if off > LIMITS["principal_offset_frac"]:
        p.problems.append(f"the principal point ({k[0, 2]:.0f}, {k[1, 2]:.0f}) px far from the image centre")
        p.causes.append("images of another resolution than the calibration's")
    if rms_px > LIMITS["intrinsics_rms_px"]:
        p.problems.append(f"a reprojection error of {rms_px:.1f} px")
        p.causes.append("the board's rows and columns given the wrong way round, or views of another board")
    return p


def hand_eye(hand_T_cam: ArrayLike, rms_mm: float, eye_to_hand: bool = False) -> Plausibility:
    """A hand-eye estimate: the residual, and (eye in hand) the camera's distance from the ECM tip."""
    T = np.asarray(hand_T_cam, dtype=np.float64)
    p = Plausibility("hand-eye calibration")
    if rms_mm > LIMITS["hand_eye_rms_mm"]:
        p.problems.append(f"an A X = X B residual of {rms_mm:.0f} mm RMS (a dVRK: under {LIMITS['hand_eye_rms_mm']:g})")
        p.causes += [
            "the quaternions in w, x, y, z order where x, y, z, w is expected (or the other way round)",
            "positions in millimetres where metres are expected",
            "--eye-to-hand given or left out",
        ]
    d = float(np.linalg.norm(T[:3, 3]))
    if not eye_to_hand and d > LIMITS["hand_eye_translation_m"]:
        p.problems.append(
            f"the camera {d * 1e3:.0f} mm from the ECM's tip frame (it sits at the scope's tip: under "
            f"{LIMITS['hand_eye_translation_m'] * 1e3:.0f} mm)"
        )
        p.causes += ["robot poses of another frame than the ECM tip (measured_cp)", "--eye-to-hand left out"]
    return p


def rigid_correction(c_T_ck: ArrayLike, fit_rms_mm: ArrayLike, heldout_mm: ArrayLike | None = None) -> Plausibility:
    """A rigid API correction ``c_T_ck``: its size against the setup joints' errors, its fit, and
    (where given) its error on the held-out touches."""
    T = np.asarray(c_T_ck, dtype=np.float64)
    p = Plausibility("API correction")
    t = float(np.linalg.norm(T[:3, 3]))
    angle = float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    if t > LIMITS["api_translation_m"] or angle > LIMITS["api_rotation_deg"]:
        p.problems.append(
            f"a correction of {t * 1e3:.0f} mm and {angle:.1f} deg (the setup joints' errors: a few cm, a few deg)"
        )
        p.causes += ["reported and actual points in different frames or units", "the columns of the CSV swapped"]
    rms = float(np.sqrt(np.mean(np.square(np.asarray(fit_rms_mm, dtype=np.float64)))))
    if rms > LIMITS["api_fit_rms_mm"]:
        p.problems.append(f"a fit that leaves {rms:.0f} mm RMS")
        p.causes += ["points of different fiducials paired", "millimetres where metres are expected"]
    held = np.asarray([] if heldout_mm is None else heldout_mm, dtype=np.float64).ravel()
    if held.size and not float(np.mean(held)) <= LIMITS["api_heldout_mm"]:
        p.problems.append(f"held-out touches {float(np.mean(held)):.0f} mm off after the correction")
        p.causes += ["the held-out rows of other fiducials, or touched with another instrument"]
    return p


def latency(latency_ns: int, search_ms: tuple[float, float] | None = None) -> Plausibility:
    """A video latency (ns): within what a video pipeline can have, and not at the edge of the search."""
    ms = float(latency_ns) * 1e-6
    p = Plausibility("temporal calibration")
    lo, hi = LIMITS["video_latency_ms"]
    if not np.isfinite(ms) or not lo <= ms <= hi:
        p.problems.append(f"a video latency of {ms:.0f} ms (a dVRK's video pipeline: 0-{hi:.0f} ms)")
        p.causes += [
            "the video and the kinematics stamped by two computers whose clocks disagree (chrony/NTP)",
            "the hand-eye of another camera, or of another ECM",
        ]
    elif search_ms is not None and min(abs(ms - search_ms[0]), abs(ms - search_ms[1])) < 1.0:
        p.problems.append(f"a latency of {ms:.0f} ms at the edge of the search ({search_ms[0]:g} to {search_ms[1]:g})")
        p.causes += ["the endoscope moved too little or too fast for the frames to tell", "the clocks disagree"]
    return p


def survey(moved_mm: dict[int, float], scale: float, rms_px: float) -> Plausibility:
    """A marker survey: how far each marker moved from the task file, the print scale, the fit."""
    p = Plausibility("marker survey")
    if moved_mm:
        mid, worst = max(moved_mm.items(), key=lambda kv: kv[1])
        if not np.isfinite(worst) or worst > LIMITS["survey_moved_mm"]:
            p.problems.append(
                f"marker {mid} {worst:.1f} mm from where the task file puts it (a build: a few tenths of a mm)"
            )
            p.causes += ["a task file of another build or version of the task", "a marker that came loose"]
    lo, hi = LIMITS["survey_scale"]
    if not lo <= scale <= hi:
        p.problems.append(f"a print scale of {scale:.3f} (a printer: within a few per mille)")
        p.causes.append("the task file's marker size in other units, or the markers printed scaled to fit a page")
    if not rms_px <= LIMITS["survey_rms_px"]:
        p.problems.append(f"a reprojection error of {rms_px:.1f} px with the surveyed map")
        p.causes.append("the stereo calibration of another endoscope, or views in which the task moved")
    return p


def refuse_registration(result: Any, task: Any) -> None:
    """Raise :class:`ImplausibleError` for a :class:`~dvstear.registration.scene.RegistrationResult`
    that fits its corners but puts the task where no endoscope sees it (a misread input: the task
    file's marker size in another unit, a calibration of another resolution), whatever the frames."""
    verdict = registration(result.c_T_s, [task.markers[m].center_s for m in result.marker_ids])
    if not verdict.ok:
        raise ImplausibleError(verdict.message(stored=False))


def registration(c_T_s: ArrayLike, marker_centres_s: ArrayLike) -> Plausibility:
    """A task registration ``c_T_s``: the markers it rests on within the endoscope's working range."""
    T = np.asarray(c_T_s, dtype=np.float64)
    centres = np.asarray(marker_centres_s, dtype=np.float64).reshape(-1, 3)
    p = Plausibility("task registration")
    if not np.all(np.isfinite(T)):
        p.problems.append("a pose with non-finite entries")
        return p
    depth = transform_points(T, centres)
    d = float(np.median(np.linalg.norm(depth, axis=1))) if len(depth) else float(np.linalg.norm(T[:3, 3]))
    lo, hi = LIMITS["registration_distance_m"]
    if not lo <= d <= hi:
        p.problems.append(
            f"the task's markers {d * 1e3:.0f} mm from the camera (the endoscope's working range: "
            f"{lo * 1e3:.0f}-{hi * 1e3:.0f} mm)"
        )
        p.causes += [
            "the task file's marker size in other units (millimetres for metres), or markers printed at another size",
            "a camera calibration for another resolution than the video",
        ]
    return p
