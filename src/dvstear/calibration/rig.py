"""The rig folder: every calibration of one stereo endoscope and its robot, with metadata.

Layout (all YAML, human-readable)::

    rig/
      rig.yaml          metadata: for each calibration, when, from what data, with which errors
      left.yaml         ROS camera_calibration file of the left eye (what the dVRK video stack reads)
      right.yaml        the right eye
      stereo.yaml       lc_T_rc
      hand_eye.yaml     ecm_T_lc, ecm_T_rc (the cameras in the ECM tip frame)
      api_correction.yaml   per PSM and eye: the paper's rigid c_T_ck (camera coordinates), the
                        pose-dependent correction (c_T_ck with joint offsets, scales and sag),
                        the ECM pose and hand-eye they were fitted with; ``model`` says which
                        one recordings use (``pose`` when fitted)
      timing.yaml       video_latency_ns: how late the video's stamps are against the kinematics
      survey_<task>.yaml   the task's markers and fiducials as built (a marker survey from the
                        hand-eye views, :mod:`dvstear.registration.survey`); every registration
                        with this rig uses them in place of the task file's

Writing one calibration never touches the others; a missing one reads as a clear error.
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dvstear import __version__
from dvstear.calibration import plausibility
from dvstear.calibration.correction_model import CorrectionModel
from dvstear.camera.io import read_ros_camera, write_ros_camera
from dvstear.camera.model import CameraModel
from dvstear.errors import DvstearError
from dvstear.geometry.transforms import check_transform
from dvstear.yamlfile import safe_load

__all__ = ["MissingCorrectionError", "Rig", "RigCorrection", "RigError"]

log = logging.getLogger(__name__)

EYES = ("left", "right")


#: the keys each rig file may hold (a hand edit with a typo is an error naming the nearest key)
_RIG_KEYS: dict[str, tuple[str, ...]] = {
    "hand_eye.yaml": ("ecm_T_lc", "ecm_T_rc"),
    "stereo.yaml": ("lc_T_rc",),
    "timing.yaml": ("video_latency_ns",),
}
#: an eye's correction: the rigid ``c_T_ck`` (``T_cor`` in rigs written before dvstear 0.16), where it
#: was fitted, and each joint-dependent model under its name (``{"c_T_ck", "joint"}``)
_CORRECTION_KEYS = (
    "c_T_ck",
    "T_cor",
    "cart_T_ecm",
    "ecm_T_c",
    *(m.value for m in CorrectionModel if m.joint_dependent),
)


def _c_T_ck(entry: dict[str, Any]) -> Any:
    """An entry's ``c_T_ck`` (older rigs: ``T_cor``, the paper's name)."""
    return entry["c_T_ck"] if "c_T_ck" in entry else entry["T_cor"]


def _check_rig_keys(f: Path, name: str, data: dict[str, Any]) -> None:
    from dvstear.validate import unknown_keys

    problem = None
    if name in _RIG_KEYS:
        problem = unknown_keys(data, _RIG_KEYS[name])
    elif name == "api_correction.yaml":
        psms = [k for k in data if re.fullmatch(r"PSM\d", str(k))]
        problem = unknown_keys(data, [*psms, "model", "models"])
        for psm in psms:
            entry = data[psm]
            if not isinstance(entry, dict):
                continue
            problem = problem or unknown_keys(entry, ("left", "right"), psm)
            for eye in ("left", "right"):
                if isinstance(entry.get(eye), dict):
                    problem = problem or unknown_keys(entry[eye], _CORRECTION_KEYS, f"{psm}.{eye}")
                    for m in CorrectionModel:
                        part = entry[eye].get(m.value) if m.joint_dependent else None
                        if isinstance(part, dict):
                            problem = problem or unknown_keys(part, ("c_T_ck", "T_cor", "joint"), f"{psm}.{eye}.{m}")
    if problem:
        raise RigError(f"{f}: {problem}")


class RigError(DvstearError):
    """A calibration is missing from the rig folder, or a rig file is malformed."""


class MissingCorrectionError(RigError):
    """The rig has no correction of the model asked for (an older rig, or one fitted rigid only)."""


def _mat(T: Any) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(T, dtype=np.float64)]


class Rig:
    """A rig folder (created on first write)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    # --- metadata -------------------------------------------------------------------------

    def metadata(self) -> dict[str, Any]:
        f = self.path / "rig.yaml"
        if not f.is_file():
            return {"dvstear_version": __version__, "calibrations": {}}
        try:
            data = safe_load(f.read_text()) or {}
        except yaml.YAMLError as exc:
            raise RigError(f"{f}: not valid YAML ({exc})") from exc
        data.setdefault("calibrations", {})
        return data

    def accepted_implausible(self) -> tuple[str, ...]:
        """The calibrations in this rig written although no dVRK could give them (``--accept-implausible``)."""
        if not (self.path / "rig.yaml").is_file():
            return ()
        cals = self.metadata().get("calibrations", {})
        return tuple(sorted(k for k, v in cals.items() if (v.get("errors") or {}).get("accepted_implausible")))

    # --- the robot the rig belongs to ----------------------------------------------------------

    def robot(self) -> dict[str, dict[str, str]]:
        """``{"serials": {arm: serial}, "tools": {psm: tool}}`` of the robot this rig was made on
        (empty where the source did not know them)."""
        data = self.metadata().get("robot") or {}
        return {k: {str(a): str(v) for a, v in (data.get(k) or {}).items()} for k in ("serials", "tools")}

    def robot_mismatch(self, serials: dict[str, str], tools: dict[str, str] | None = None) -> list[str]:
        """What differs between this rig's robot and ``serials``/``tools`` (arms both know only)."""
        mine, tools = self.robot(), tools or {}
        out = [
            f"{arm}: serial {mine['serials'][arm]} in the rig, {serials[arm]} now"
            for arm in sorted(set(mine["serials"]) & set(serials))
            if mine["serials"][arm] != serials[arm]
        ]
        out += [
            f"{psm}: the rig's API correction was made with {mine['tools'][psm]}, the arm holds {tools[psm]} now"
            for psm in sorted(set(mine["tools"]) & set(tools))
            if tools[psm] != mine["tools"][psm]
        ]
        return out

    def check_robot(self, serials: dict[str, str], tools: dict[str, str] | None = None, other: bool = False) -> None:
        """Refuse (:class:`RigError`) a rig made on another robot, or with other instruments, unless
        ``other`` (then it is said in the log). Arms whose serial is unknown on either side pass."""
        problems = self.robot_mismatch(serials, tools)
        if not problems:
            if not serials:
                log.info("%s: the robot's serial numbers are unknown (--console): the rig is not checked", self.path)
            return
        text = f"{self.path} was made on another robot or with other instruments: " + "; ".join(problems)
        if not other:
            raise RigError(
                text + ". Its hand-eye and API corrections belong to that robot: calibrate this one into a new rig, "
                "or pass --other-robot to use it anyway"
            )
        log.warning("%s (used anyway: --other-robot)", text)

    def bind_robot(self, serials: dict[str, str], tools: dict[str, str] | None = None, other: bool = False) -> None:
        """Before a calibration is written: the rig records the robot it is of (its arms' serials, the
        PSMs' instruments); a rig of another robot is refused unless ``other``."""
        self.check_robot(serials, tools, other)
        meta = self.metadata()
        robot = meta.get("robot") or {}
        for key, value in (("serials", serials), ("tools", tools or {})):
            robot[key] = {**(robot.get(key) or {}), **{str(k): str(v) for k, v in value.items()}}
        meta["robot"] = robot
        self._write("rig.yaml", meta)

    def _record(self, kind: str, source: str, errors: dict[str, Any]) -> None:
        meta = self.metadata()
        meta["dvstear_version"] = __version__
        meta["calibrations"][kind] = {
            "when": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "source": source,
            "errors": errors,
        }
        self._write("rig.yaml", meta)

    def _write(self, name: str, data: Any) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        tmp = self.path / f".{name}.tmp"
        tmp.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120))
        os.replace(tmp, self.path / name)  # atomic: a crash never leaves half a file

    def _read(self, name: str, what: str) -> dict[str, Any]:
        f = self.path / name
        if not self.path.is_dir():
            raise RigError(
                f"{self.path}: no such rig folder (a typo? a rig is made by `dvstear calibrate ... --rig "
                f"{self.path}` or `dvstear calibrate twin --rig {self.path}`)"
            )
        if not f.is_file():
            raise RigError(f"{self.path}: no {what} yet ({name} missing); run the matching `dvstear calibrate` command")
        try:
            data = safe_load(f.read_text())
        except yaml.YAMLError as exc:
            raise RigError(f"{f}: not valid YAML ({exc})") from exc
        if not isinstance(data, dict):
            raise RigError(f"{f}: malformed")
        _check_rig_keys(f, name, data)
        return data

    # --- cameras --------------------------------------------------------------------------

    def save_camera(
        self, eye: str, camera: CameraModel, source: str, errors: dict[str, Any], accept_implausible: bool = False
    ) -> None:
        """Every ``save_*`` holds the estimate against what a dVRK can produce first
        (:mod:`dvstear.calibration.plausibility`): an impossible one is refused, nothing written,
        unless ``accept_implausible`` (then it is marked so in ``rig.yaml``)."""
        if eye not in EYES:
            raise RigError(f"eye must be left or right, got {eye}")
        errors = {
            **errors,
            **plausibility.refuse(
                plausibility.intrinsics(eye, camera.K, (camera.width, camera.height), float(errors.get("rms_px", 0.0))),
                accept_implausible,
            ),
        }
        named = CameraModel(camera.width, camera.height, camera.K, camera.D, camera.R, camera.P, eye)
        self.path.mkdir(parents=True, exist_ok=True)
        write_ros_camera(self.path / f"{eye}.yaml", named)
        self._record(f"intrinsics_{eye}", source, errors)

    def camera(self, eye: str) -> CameraModel:
        f = self.path / f"{eye}.yaml"
        if not f.is_file():
            raise RigError(
                f"{self.path}: no {eye} camera intrinsics yet; "
                f"run `dvstear calibrate camera --rig {self.path} --eye {eye}`"
            )
        return read_ros_camera(f)

    def save_stereo(self, lc_T_rc: Any, source: str, errors: dict[str, Any], accept_implausible: bool = False) -> None:
        """``lc_T_rc``; with both cameras in the rig, their files get the stereo rectification (``R``, ``P``)."""
        lc_T_rc = check_transform(lc_T_rc, name="lc_T_rc")
        errors = {**errors, **plausibility.refuse(plausibility.stereo(lc_T_rc), accept_implausible)}
        self._write("stereo.yaml", {"lc_T_rc": _mat(lc_T_rc)})
        self._record("stereo", source, errors)
        if (self.path / "left.yaml").is_file() and (self.path / "right.yaml").is_file():
            from dvstear.calibration.intrinsics import rectify_stereo

            left, right = rectify_stereo(self.camera("left"), self.camera("right"), lc_T_rc)
            write_ros_camera(self.path / "left.yaml", left)
            write_ros_camera(self.path / "right.yaml", right)

    def lc_T_rc(self) -> np.ndarray:
        return check_transform(self._read("stereo.yaml", "stereo calibration")["lc_T_rc"], name="lc_T_rc")

    # --- the task as built ----------------------------------------------------------------

    @staticmethod
    def survey_file(task_name: str) -> str:
        """The survey's file name in the rig folder."""
        return "survey_" + re.sub(r"[^A-Za-z0-9_.-]+", "_", task_name) + ".yaml"

    def save_survey(self, survey: Any, source: str, accept_implausible: bool = False) -> None:
        """Store a :class:`~dvstear.registration.survey.SurveyResult` (one per task); a survey no
        task build gives (a marker centimetres off, another print scale) is refused."""
        marks = plausibility.refuse(
            plausibility.survey(survey.moved_mm, survey.scale, survey.rms_px), accept_implausible
        )
        name = self.survey_file(survey.task_name)
        self._write(name, survey.to_dict())
        moved = max(survey.moved_mm.values()) if survey.moved_mm else 0.0
        self._record(
            f"survey_{survey.task_name}",
            source,
            {
                "views": survey.views,
                "rms_px": survey.rms_px,
                "rms_px_file": survey.rms_px_file,
                "max_moved_mm": moved,
                **marks,
            },
        )

    def survey(self, task_name: str) -> Any:
        """The task's marker survey, or None when the rig has none."""
        from dvstear.registration.survey import SurveyResult

        name = self.survey_file(task_name)
        if not (self.path / name).is_file():
            return None
        return SurveyResult.from_dict(self._read(name, "marker survey"), source=str(self.path / name))

    def as_built(self, task: Any) -> Any:
        """``task`` with its markers where this rig's survey found them (the task itself without a survey)."""
        survey = self.survey(task.name)
        return task if survey is None else survey.apply(task, f"in {self.path}")

    def has_stereo(self) -> bool:
        return (self.path / "stereo.yaml").is_file()

    def stereo_or_none(self) -> np.ndarray | None:
        """``lc_T_rc`` when the rig has a stereo calibration (the stereo registration uses it), else None."""
        return self.lc_T_rc() if self.has_stereo() else None

    # --- hand-eye -------------------------------------------------------------------------

    def save_hand_eye(
        self, eye: str, ecm_T_c: Any, source: str, errors: dict[str, Any], accept_implausible: bool = False
    ) -> None:
        rms = float(errors.get("fit_rms_mm", 0.0))
        errors = {**errors, **plausibility.refuse(plausibility.hand_eye(ecm_T_c, rms), accept_implausible)}
        data = self._read("hand_eye.yaml", "hand-eye") if (self.path / "hand_eye.yaml").is_file() else {}
        data[f"ecm_T_{eye[0]}c"] = _mat(check_transform(ecm_T_c, tol=1e-5, name="ecm_T_c"))
        self._write("hand_eye.yaml", data)
        self._record(f"hand_eye_{eye}", source, errors)

    def ecm_T_c(self, eye: str) -> np.ndarray:
        data = self._read("hand_eye.yaml", "hand-eye calibration")
        key = f"ecm_T_{eye[0]}c"
        if key not in data:
            raise RigError(f"{self.path}/hand_eye.yaml: no {key}; calibrate the {eye} camera's hand-eye")
        return check_transform(data[key], tol=1e-5, name=key)

    # --- API correction -------------------------------------------------------------------

    def save_api_correction(
        self,
        psm: str,
        eye: str,
        c_T_ck: Any,
        source: str,
        errors: dict[str, Any],
        cart_T_ecm: Any | None = None,
        ecm_T_c: Any | None = None,
        joint_models: Mapping[str, dict[str, Any]] | None = None,
        model: str | None = None,
        accept_implausible: bool = False,
    ) -> None:
        """Store the API correction of ``psm`` for ``eye``.

        ``c_T_ck`` is the rigid correction (the paper's); ``joint_models`` the joint-dependent ones
        by model name, each ``{"c_T_ck": 4x4, "joint": JointCorrection.to_dict()}``. ``model``: which
        one recordings of ``psm`` use (default: the pose-dependent one when it is given, else rigid).

        ``cart_T_ecm`` (the reported ECM pose of the touches) and ``ecm_T_c`` (the hand-eye used)
        let a later registration at another ECM pose carry it over.
        """
        fit = float(errors.get("fit_mm", errors.get("fit_rms_mm", 0.0)))
        errors = {**errors, **plausibility.refuse(plausibility.rigid_correction(c_T_ck, fit), accept_implausible)}
        given = {CorrectionModel.parse(k, f"{psm} / {eye}: "): v for k, v in (joint_models or {}).items()}
        if CorrectionModel.RIGID in given:
            raise RigError("the rigid correction is c_T_ck itself, not one of joint_models")
        default = CorrectionModel.POSE if CorrectionModel.POSE in given else CorrectionModel.RIGID
        try:
            chosen = CorrectionModel.parse(model, f"the model of {psm}: ") if model is not None else default
        except DvstearError as exc:
            raise RigError(str(exc)) from None
        if chosen.joint_dependent and chosen not in given:
            raise RigError(f"the model of {psm} is {chosen} but no {chosen} correction is given")
        data = (
            self._read("api_correction.yaml", "API correction") if (self.path / "api_correction.yaml").is_file() else {}
        )
        entry: dict[str, Any] = {"c_T_ck": _mat(check_transform(c_T_ck, tol=1e-5, name="c_T_ck"))}
        if cart_T_ecm is not None:
            entry["cart_T_ecm"] = _mat(check_transform(cart_T_ecm, tol=1e-5, name="cart_T_ecm"))
        if ecm_T_c is not None:
            entry["ecm_T_c"] = _mat(check_transform(ecm_T_c, tol=1e-5, name="ecm_T_c"))
        for m, part in given.items():
            entry[m.value] = {
                "c_T_ck": _mat(check_transform(part["c_T_ck"], tol=1e-5, name=f"{m} c_T_ck")),
                "joint": dict(part["joint"]),
            }
        data.setdefault(psm, {})[eye] = entry
        data["model"] = str(default if given else data.get("model", CorrectionModel.RIGID.value))
        data.setdefault("models", {})[psm] = str(chosen)
        self._write("api_correction.yaml", data)
        self._record(f"api_correction_{psm}_{eye}", source, errors)

    def correction_model(self, psm: str | None = None) -> CorrectionModel:
        """Which correction recordings of ``psm`` use (:class:`CorrectionModel`), as chosen when the
        corrections were fitted (the one with the smaller held-out error)."""
        data = self._read("api_correction.yaml", "API correction")
        models = data.get("models") or {}
        model = models.get(psm, data.get("model", "rigid")) if psm is not None else data.get("model", "rigid")
        try:
            return CorrectionModel.parse(model, f"{self.path}/api_correction.yaml: ")
        except DvstearError as exc:
            raise RigError(str(exc)) from None

    def correction(self, psm: str, eye: str, model: str | None = None) -> RigCorrection:
        """The stored correction of ``psm`` / ``eye``, as ``model`` (default: the rig's choice)."""
        data = self._read("api_correction.yaml", "API correction")
        where = f"{self.path}/api_correction.yaml"
        try:
            entry = data[psm][eye]
        except (KeyError, TypeError):
            raise RigError(f"{where}: no correction for {psm} / {eye} camera") from None
        if isinstance(entry, list):  # written by dvstear 0.1 before the pose correction: a plain matrix
            entry = {"c_T_ck": entry}
        try:
            chosen = CorrectionModel.parse(model, "") if model is not None else self.correction_model(psm)
        except DvstearError as exc:
            raise RigError(str(exc)) from None
        try:
            if chosen.joint_dependent:
                if chosen.value not in entry:
                    raise MissingCorrectionError(
                        f"{where}: {psm} / {eye} has no {chosen} correction ({chosen.description}); refit it "
                        "(dvstear calibrate api) or use --correction rigid"
                    )
                T = check_transform(_c_T_ck(entry[chosen.value]), tol=1e-5, name=f"{chosen} c_T_ck {psm} {eye}")
                joint = dict(entry[chosen.value]["joint"])
            else:
                T, joint = check_transform(_c_T_ck(entry), tol=1e-5, name=f"c_T_ck {psm} {eye}"), None
            cart = check_transform(entry["cart_T_ecm"], tol=1e-5, name="cart_T_ecm") if "cart_T_ecm" in entry else None
            ecm_T_c = check_transform(entry["ecm_T_c"], tol=1e-5, name="ecm_T_c") if "ecm_T_c" in entry else None
        except (KeyError, TypeError, ValueError, DvstearError) as exc:
            if isinstance(exc, RigError):
                raise
            raise RigError(f"{where}: {psm} / {eye} is malformed ({exc})") from exc
        return RigCorrection(chosen, T, cart, ecm_T_c, joint)

    def c_T_ck(self, psm: str, eye: str) -> np.ndarray:
        """The paper's rigid ``c_T_ck`` of ``psm`` / ``eye`` as fitted (at its ECM pose)."""
        return self.correction(psm, eye, "rigid").c_T_ck

    # --- temporal calibration ------------------------------------------------------------

    def save_video_latency(
        self,
        latency_ns: int,
        source: str,
        errors: dict[str, Any],
        accept_implausible: bool = False,
        search_ms: tuple[float, float] | None = None,
    ) -> None:
        """How much later a video frame is stamped than the moment it shows (ns; kinematics as the
        clock). A latency no video pipeline has (or one at the edge of ``search_ms``) is refused."""
        errors = {**errors, **plausibility.refuse(plausibility.latency(latency_ns, search_ms), accept_implausible)}
        self._write("timing.yaml", {"video_latency_ns": int(latency_ns)})
        self._record("video_latency", source, errors)

    def has_video_latency(self) -> bool:
        return (self.path / "timing.yaml").is_file()

    def video_latency_ns(self) -> int:
        data = self._read("timing.yaml", "temporal calibration")
        try:
            return int(data["video_latency_ns"])
        except (KeyError, TypeError, ValueError):
            raise RigError(f"{self.path}/timing.yaml: no video_latency_ns") from None


@dataclass(frozen=True)
class RigCorrection:
    """One stored correction: ``model``, ``c_T_ck`` at the fit, where it was fitted, the joint part."""

    model: CorrectionModel
    c_T_ck: np.ndarray
    cart_T_ecm: np.ndarray | None  # the reported ECM pose of the touches (None: an older rig)
    ecm_T_c: np.ndarray | None
    joint: dict[str, Any] | None  # JointCorrection.to_dict() for the pose model
