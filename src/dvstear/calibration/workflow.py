"""The calibration workflows a person runs at the console, from collected data to the rig folder.

One place for what ``dvstear calibrate collect camera|hand-eye|api`` and the operator app's
calibration wizard both do with the data they collected: fit, write the rig exactly as the other
commands do, and give a verdict (good, or redo and why) against stated thresholds. Collection
itself is incremental here (:class:`BoardViewCollector`, :class:`HandEyeCollector`) so that a caller
with its own loop (the app) and a blocking command share it; the touches use
:class:`~dvstear.calibration.collect.TouchCollector`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.calibration import plausibility
from dvstear.calibration.collect import HandEyeSample, TouchSample, touches_from_samples
from dvstear.calibration.correction_model import CorrectionModel
from dvstear.calibration.handeye import HandEyeFit, fit_hand_eye
from dvstear.calibration.intrinsics import (
    BoardView,
    CalibrationError,
    StereoResult,
    calibrate_stereo,
)
from dvstear.calibration.rig import Rig
from dvstear.registration.scene import RegistrationResult
from dvstear.registration.survey import SurveyResult
from dvstear.tasks.definition import TaskDefinition

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = [
    "THRESHOLDS",
    "ApiOutcome",
    "HandEyeOutcome",
    "IntrinsicsOutcome",
    "Verdict",
    "corrections_from_touches",
    "hand_eye_from_samples",
    "intrinsics_from_views",
]

#: What a good calibration is. Reprojection error of the intrinsics (the paper's Table II: 0.25 px
#: and less), the image area the board covered, the held-out hand-eye error (Table III: about 1.5 mm
#: and 1 deg on a real dVRK), the held-out API-correction error (Table IV: 0.55 mm mean; a real
#: touch is within about 1 mm).
THRESHOLDS = {
    "intrinsics_rms_px": 0.5,
    "intrinsics_coverage": 0.5,
    "intrinsics_views": 10,
    "hand_eye_heldout_mm": 3.0,
    "hand_eye_heldout_deg": 1.5,
    "api_heldout_mm": 2.0,
}


@dataclass
class Verdict:
    """Good, or redo with the reasons (one line each, saying what to do)."""

    good: bool = True
    reasons: list[str] = field(default_factory=list)
    #: what is worth knowing about a result that stands (e.g. a fitted parameter on its bound)
    notes: list[str] = field(default_factory=list)

    def fail(self, reason: str) -> None:
        self.good = False
        self.reasons.append(reason)

    def note(self, text: str) -> None:
        self.notes.append(text)

    def text(self) -> str:
        head = "good" if self.good else "redo: " + "; ".join(self.reasons)
        return head + (f" (note: {'; '.join(self.notes)})" if self.notes else "")


# --- camera intrinsics -------------------------------------------------------------------------------


@dataclass
class IntrinsicsOutcome:
    stereo: StereoResult
    coverage: float
    verdict: Verdict


def intrinsics_from_views(
    rig: Rig | None,
    left: Sequence[BoardView],
    right: Sequence[BoardView],
    size: tuple[int, int],
    source: str,
    coverage: float | None = None,
    accept_implausible: bool = False,
) -> IntrinsicsOutcome:
    """Both cameras and their stereo pose from paired views; written into ``rig`` (as ``calibrate stereo``)."""
    if len(left) < 3:
        raise CalibrationError(f"{len(left)} board views: the intrinsics need at least 3 (10 or more to be good)")
    stereo = calibrate_stereo(list(left), list(right), size)
    if rig is not None:
        # judged all three before any is written: an implausible stereo pose leaves the rig as it was
        for eye, cam in (("left", stereo.left), ("right", stereo.right)):
            plausibility.refuse(plausibility.intrinsics(eye, cam.camera.K, size, cam.rms_px), accept_implausible)
        plausibility.refuse(plausibility.stereo(stereo.lc_T_rc), accept_implausible)
        for eye, cam in (("left", stereo.left), ("right", stereo.right)):
            rig.save_camera(
                eye,
                cam.camera,
                f"{source}: {len(cam.used)} views",
                {"rms_px": cam.rms_px},
                accept_implausible=accept_implausible,
            )
        rig.save_stereo(stereo.lc_T_rc, source, {"rms_px": stereo.rms_px}, accept_implausible=accept_implausible)
    t = THRESHOLDS
    v = Verdict()
    worst = max(stereo.left.rms_px, stereo.right.rms_px)
    if worst > t["intrinsics_rms_px"]:
        v.fail(f"reprojection error {worst:.2f} px > {t['intrinsics_rms_px']} px (focus, a flat board, no motion blur)")
    if len(left) < t["intrinsics_views"]:
        v.fail(f"only {len(left)} views (collect at least {t['intrinsics_views']:.0f})")
    if coverage is not None and coverage < t["intrinsics_coverage"]:
        v.fail(
            f"the board covered {100 * coverage:.0f} % of the image (< {100 * t['intrinsics_coverage']:.0f} %): "
            "show it near the corners and edges too"
        )
    return IntrinsicsOutcome(stereo, float("nan") if coverage is None else coverage, v)


# --- hand-eye -----------------------------------------------------------------------------------------


@dataclass
class HandEyeOutcome:
    fits: dict[str, HandEyeFit]
    survey: SurveyResult | None
    samples: list[HandEyeSample]
    verdict: Verdict
    #: the task with its markers where the survey found them (None without a survey)
    built: TaskDefinition | None = None


def hand_eye_from_samples(
    rig: Rig,
    samples: Sequence[HandEyeSample],
    task: TaskDefinition,
    n_fit: int,
    source: str,
    survey: bool = True,
    accept_implausible: bool = False,
) -> HandEyeOutcome:
    """Survey the markers from the fit poses' views (with the rig's stereo calibration), then both eyes'
    hand-eye from the first ``n_fit`` samples, the rest held out; written into ``rig``.

    What ``dvstear calibrate collect hand-eye`` and the wizard do with their samples.
    """
    samples = list(samples)
    if len(samples) < max(3, n_fit):
        raise CalibrationError(f"only {len(samples)} still ECM poses were registered (needed {n_fit})")
    lc_T_rc = rig.stereo_or_none()
    result_survey = built = None
    if survey and lc_T_rc is not None:
        from dvstear.calibration.collect import survey_hand_eye_samples

        result_survey, built, samples = survey_hand_eye_samples(samples, task, lc_T_rc, n_fit=n_fit)
        rig.save_survey(
            result_survey, f"{source}, {result_survey.views} hand-eye views", accept_implausible=accept_implausible
        )
        if len(samples) < n_fit:
            raise CalibrationError(f"only {len(samples)} ECM poses register against the surveyed markers")
    elif survey:
        log.warning("no stereo calibration in the rig: the markers are not surveyed (calibrate the cameras first)")
    fit, test = samples[:n_fit], samples[n_fit:]
    fits: dict[str, HandEyeFit] = {}
    v = Verdict()
    t = THRESHOLDS
    for eye in ("left", "right"):
        fits[eye] = fit_hand_eye(
            np.stack([s.cart_T_ecm for s in fit]),
            np.stack([getattr(s, eye).c_T_s for s in fit]),
            np.stack([s.cart_T_ecm for s in test]) if len(test) >= 2 else None,
            np.stack([getattr(s, eye).c_T_s for s in test]) if len(test) >= 2 else None,
        )
    # both eyes judged before either is written: a refusal leaves the rig's hand-eye as it was
    for res in fits.values():
        plausibility.refuse(plausibility.hand_eye(res.hand_T_cam, res.result.rms_mm), accept_implausible)
    for eye, res in fits.items():
        rig.save_hand_eye(
            eye, res.hand_T_cam, f"{source}, {len(fit)} ECM poses", res.errors(), accept_implausible=accept_implausible
        )
        if res.heldout_mm.size == 0:
            v.fail(f"{eye}: no held-out poses, so no error to judge by (collect 2 or more beyond the fit)")
            continue
        mm, deg = float(res.heldout_mm.mean()), float(res.heldout_deg.mean())
        if mm > t["hand_eye_heldout_mm"] or deg > t["hand_eye_heldout_deg"]:
            v.fail(
                f"{eye}: held-out error {mm:.2f} mm / {deg:.2f} deg (good: <= {t['hand_eye_heldout_mm']} mm, "
                f"<= {t['hand_eye_heldout_deg']} deg): add poses with larger rotations about different axes"
            )
    return HandEyeOutcome(fits, result_survey, samples, v, built)


# --- API correction -----------------------------------------------------------------------------------


@dataclass
class ApiOutcome:
    fit: Any  # kinematic_correction.CorrectionFit
    model: CorrectionModel  # what recordings of this PSM use
    verdict: Verdict

    def lines(self) -> list[str]:
        out = []
        for eye in ("left", "right"):
            r = self.fit.rigid[eye]
            held = ", ".join(f"{self.fit.heldout_mm(m, eye):.3f} mm {m}" for m in CorrectionModel)
            out.append(
                f"{self.fit.psm} {eye}: held-out error {held} (rigid: the paper's; uncorrected "
                f"{r.uncorrected_heldout_mm.mean():.1f} mm); fit {np.mean(r.fit_residual_mm):.3f} mm"
            )
        return out


def corrections_from_touches(
    rig: Rig,
    psm: str,
    tool: str,
    samples: Sequence[TouchSample],
    joint_stream: Sequence[Array] | None,
    task: TaskDefinition,
    registrations: tuple[RegistrationResult, RegistrationResult],
    n_fit: int,
    source: str,
    accept_implausible: bool = False,
    n_test: int | None = None,
) -> ApiOutcome:
    """Every correction model of ``psm`` from its touches (the first ``n_fit`` fit, the next
    ``n_test`` held out: default the rest), each refitted on every touch and written into ``rig`` with
    the model recordings use."""
    from dvstear.calibration.kinematic_correction import fit_corrections, save_corrections
    from dvstear.kinematics.tools import jaw_tip_psm, psm_for_tool

    if len(samples) < n_fit + 2:
        raise CalibrationError(f"only {len(samples)} fiducials were touched (needed {n_fit + 2}: {n_fit} to fit)")
    touches = touches_from_samples(samples, task, joint_stream)
    fit = fit_corrections(
        psm,
        tool,
        touches,
        {"left": registrations[0].c_T_s, "right": registrations[1].c_T_s},
        {"left": rig.ecm_T_c("left"), "right": rig.ecm_T_c("right")},
        jaw_tip_psm(tool),  # the touching point of the instrument this PSM holds
        psm_for_tool(tool),
        fit=range(n_fit),
        test=range(n_fit, len(samples) if n_test is None else min(len(samples), n_fit + n_test)),
    )
    model = save_corrections(
        rig, fit, f"{source}, {len(samples)} fiducials, tool {tool}", accept_implausible=accept_implausible
    )
    v = Verdict()
    limit = THRESHOLDS["api_heldout_mm"]
    for eye in ("left", "right"):
        best = min(fit.heldout_mm(m, eye) for m in CorrectionModel)
        if not best <= limit:
            v.fail(
                f"{eye}: held-out error {best:.2f} mm > {limit} mm: touch each fiducial with the closed jaw tip, "
                "still, and vary the instrument's orientation between touches"
            )
        for m in CorrectionModel:
            flags = getattr(fit.kept[m][eye], "flags", ())
            if flags:
                v.note(
                    f"{eye}: {m.description} is not physical ({'; '.join(flags)}): it absorbs an error it does not "
                    "model; the rig keeps it, recorded as such"
                )
    return ApiOutcome(fit, model, v)
