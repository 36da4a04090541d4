"""The task's marker map as built: a bundle adjustment of the markers' poses from many stereo views.

A task is built to a tolerance: each marker is glued a few tenths of a millimetre and a fraction of a
degree off where the task file puts it, and printed at the printer's scale. Registering against the
file's layout then leaves a pose error that depends on which markers a view sees and how (on the
twin, 0.4 to 1.7 deg per registration, enough to turn a hand-eye calibration 2.7 deg wrong); a
constant error would cancel between the recording and the playback, a view-dependent one does not.

:func:`survey_markers` estimates where the markers really are from the views the hand-eye
calibration collects anyway (the ECM moved through a dozen or more still poses, both eyes, the task
in view). Unknowns: each view's ``lc_T_s`` (6), each seen marker's rigid displacement from its file
pose about its centre (6), and one print scale of the markers' size (1). Residuals: the corners'
reprojection errors in both eyes (the stereo calibration fixed), robust (soft-L1, 1 px), and a weak
prior per marker toward the file (``prior_shift_m``, ``prior_rotation_rad``, ``prior_scale``: a
build's tolerances, several times the expected error, so the images decide). scipy's
``least_squares`` with the problem's sparsity: no maintained Python package does ArUco marker-map
bundle adjustment with a stereo rig and a prior layout (OpenCV has none; the MarkerMapper of the
ArUco library is C++ and monocular).

The gauge (the map's pose as a whole, which images cannot tell) is fixed to the task file: the
surveyed corners are moved by the rigid transform that best fits them to the file's corners
(Kabsch), so the task frame stays the file's in the least-squares sense. Fiducials that are marker
corners (the paper's touch targets) move with their marker; other fiducials stay where the file puts
them.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.errors import DvstearError
from dvstear.registration.aruco import Detection, RegistrationError
from dvstear.registration.scene import register_stereo
from dvstear.tasks.definition import Marker, TaskDefinition

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = ["SurveyError", "SurveyResult", "SurveyView", "survey_markers"]


class SurveyError(DvstearError):
    """The views do not determine the marker map (too few, or the markers seen too rarely)."""


@dataclass(frozen=True)
class SurveyView:
    """One still view of the task: the detections of its frames in both eyes and the cameras used."""

    left: Sequence[Detection]
    right: Sequence[Detection]
    cameras: tuple[CameraModel, CameraModel]


@dataclass(frozen=True)
class SurveyResult:
    """The surveyed marker map in the task frame (gauge fixed to the task file)."""

    task_name: str
    markers: dict[int, Array]  # id -> corners (4, 3), metres
    fiducials: dict[str, Array]
    observed: list[int]  # markers the views saw (the others keep their file pose)
    views: int
    rms_px: float  # corner reprojection error with the surveyed map
    rms_px_file: float  # the same views registered against the file's map
    scale: float  # the markers' print scale (1.0 = as the file)
    moved_mm: dict[int, float] = field(default_factory=dict)  # per marker: its largest corner displacement

    def apply(self, task: TaskDefinition, where: str = "") -> TaskDefinition:
        """``task`` with this survey's markers and fiducials (refuses another task's survey)."""
        if task.name != self.task_name:
            raise SurveyError(f"this survey is of the task {self.task_name!r}, not {task.name!r}")
        missing = sorted(set(self.markers) ^ set(task.markers))
        if missing:
            raise SurveyError(
                f"the survey{' ' + where if where else ''} and the task file {task.source} disagree on the "
                f"markers {missing}: survey the task again (`dvstear calibrate collect hand-eye`)"
            )
        markers = {
            mid: Marker(task.markers[mid].id, np.asarray(c, dtype=np.float64)) for mid, c in self.markers.items()
        }
        fiducials = {k: np.asarray(v, dtype=np.float64) for k, v in self.fiducials.items() if k in task.fiducials}
        fiducials.update({k: v for k, v in task.fiducials.items() if k not in fiducials})
        source = f"{task.source} (surveyed{' ' + where if where else ''})"
        return dataclasses.replace(task, markers=markers, fiducials=fiducials, source=source)

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task_name,
            "views": self.views,
            "rms_px": self.rms_px,
            "rms_px_file": self.rms_px_file,
            "scale": self.scale,
            "observed": list(self.observed),
            "moved_mm": {int(k): float(v) for k, v in self.moved_mm.items()},
            "markers": {int(k): np.asarray(v).tolist() for k, v in self.markers.items()},
            "fiducials": {k: np.asarray(v).tolist() for k, v in self.fiducials.items()},
        }

    @staticmethod
    def from_dict(data: dict[str, Any], source: str = "<survey>") -> SurveyResult:
        try:
            markers = {int(k): np.asarray(v, dtype=np.float64).reshape(4, 3) for k, v in data["markers"].items()}
            fiducials = {str(k): np.asarray(v, dtype=np.float64).reshape(3) for k, v in data["fiducials"].items()}
            out = SurveyResult(
                task_name=str(data["task"]),
                markers=markers,
                fiducials=fiducials,
                observed=[int(i) for i in data.get("observed", [])],
                views=int(data.get("views", 0)),
                rms_px=float(data.get("rms_px", float("nan"))),
                rms_px_file=float(data.get("rms_px_file", float("nan"))),
                scale=float(data.get("scale", 1.0)),
                moved_mm={int(k): float(v) for k, v in (data.get("moved_mm") or {}).items()},
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise SurveyError(f"{source}: not a marker survey ({exc})") from exc
        for mid, c in out.markers.items():
            if not np.all(np.isfinite(c)):
                raise SurveyError(f"{source}: marker {mid} has non-finite corners")
        return out


def _rt(x: Array) -> tuple[Array, Array]:
    """Rotation matrix and translation of a 6-vector (rotation vector, translation)."""
    return cv2.Rodrigues(np.ascontiguousarray(x[:3]))[0], x[3:6]


def _kabsch(src: Array, dst: Array) -> tuple[Array, Array]:
    """R, t minimising |R src + t - dst| (rows are points)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cd - R @ cs


def survey_markers(
    views: Sequence[SurveyView],
    task: TaskDefinition,
    lc_T_rc: Array,
    prior_shift_m: float = 1e-3,
    prior_rotation_rad: float = float(np.radians(2.0)),
    prior_scale: float = 0.01,
    min_views: int = 4,
    threshold_px: float = 3.0,
) -> SurveyResult:
    """Bundle-adjust the task's marker poses over ``views`` (module docstring); the gauge is the file's."""
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    rc_T_lc = np.linalg.inv(np.asarray(lc_T_rc, dtype=np.float64))
    starts: list[Array] = []
    used: list[SurveyView] = []
    for v in views:
        try:
            left, _ = register_stereo(v.left, v.right, task, v.cameras, lc_T_rc, n_detect=2)
        except RegistrationError as exc:
            log.info("survey: a view left out (%s)", exc)
            continue
        starts.append(left.c_T_s)
        used.append(v)
    if len(used) < min_views:
        raise SurveyError(
            f"only {len(used)} views registered (need {min_views}): move the endoscope through more still "
            "poses with the task's markers in view"
        )
    # observations: (view, eye, marker, 4 corners in px)
    obs: list[tuple[int, int, int, Array]] = []
    for vi, v in enumerate(used):
        for eye, dets in enumerate((v.left, v.right)):
            for det in dets:
                for mid, corners in det.as_dict().items():
                    if mid in task.markers:
                        obs.append((vi, eye, mid, np.asarray(corners, dtype=np.float64)))
    seen_views: dict[int, set[int]] = {}
    for vi, _eye, mid, _c in obs:
        seen_views.setdefault(mid, set()).add(vi)
    observed = sorted(m for m, s in seen_views.items() if len(s) >= 2)
    if len(observed) < 2:
        raise SurveyError(f"only {len(observed)} markers were seen in two views or more: the map needs at least 2")
    obs = [o for o in obs if o[2] in observed]
    V, M = len(used), len(observed)
    m_index = {m: i for i, m in enumerate(observed)}
    file_c = {m: task.markers[m].corners_s for m in observed}
    centre = {m: c.mean(axis=0) for m, c in file_c.items()}
    n_par = 6 * V + 6 * M + 1
    groups: dict[tuple[int, int], list[int]] = {}
    for k, (vi, eye, _m, _c) in enumerate(obs):
        groups.setdefault((vi, eye), []).append(k)
    n_res = 8 * len(obs) + 6 * M + 1

    def corners_of(x: Array) -> dict[int, Array]:
        scale = 1.0 + x[-1]
        out = {}
        for m in observed:
            R, t = _rt(x[6 * V + 6 * m_index[m] :])
            out[m] = centre[m] + scale * (file_c[m] - centre[m]) @ R.T + t
        return out

    def residuals(x: Array, robust_obs: bool = True) -> Array:
        corners = corners_of(x)
        res = np.empty(n_res)
        for (vi, eye), ks in groups.items():
            R, t = _rt(x[6 * vi :])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, t
            if eye == 1:
                T = rc_T_lc @ T
            pts = np.concatenate([corners[obs[k][2]] for k in ks])
            img = np.concatenate([obs[k][3] for k in ks])
            cam = used[vi].cameras[eye]
            rvec = cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0]
            proj, _ = cv2.projectPoints(pts, rvec, np.ascontiguousarray(T[:3, 3]), cam.K, cam.D)
            d = (proj.reshape(-1, 2) - img).ravel()
            for j, k in enumerate(ks):
                res[8 * k : 8 * k + 8] = d[8 * j : 8 * j + 8]
        p = x[6 * V : 6 * V + 6 * M].reshape(M, 6)
        base = 8 * len(obs)
        res[base : base + 6 * M] = np.concatenate(
            [p[:, :3] / prior_rotation_rad, p[:, 3:] / prior_shift_m], axis=1
        ).ravel()
        res[-1] = x[-1] / prior_scale
        return res

    sparsity = lil_matrix((n_res, n_par), dtype=int)
    for k, (vi, _eye, m, _c) in enumerate(obs):
        rows = slice(8 * k, 8 * k + 8)
        sparsity[rows, 6 * vi : 6 * vi + 6] = 1
        j = 6 * V + 6 * m_index[m]
        sparsity[rows, j : j + 6] = 1
        sparsity[rows, n_par - 1] = 1
    for i in range(6 * M):
        sparsity[8 * len(obs) + i, 6 * V + i] = 1
    sparsity[n_res - 1, n_par - 1] = 1

    x0 = np.zeros(n_par)
    for vi, T in enumerate(starts):
        x0[6 * vi : 6 * vi + 3] = cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0].ravel()
        x0[6 * vi + 3 : 6 * vi + 6] = T[:3, 3]
    n_img = 8 * len(obs)

    def rms(x: Array) -> float:
        r = residuals(x)[:n_img].reshape(-1, 2)
        e = np.linalg.norm(r, axis=1)
        return float(np.sqrt(np.mean(e[e < threshold_px] ** 2)))

    # the file's layout, each view's pose fitted to it (the markers held): what the survey improves on
    hold = sparsity.tocsc()[:, : 6 * V]
    fixed = least_squares(
        lambda xv: residuals(np.concatenate([xv, x0[6 * V :]]))[:n_img],
        x0[: 6 * V],
        jac_sparsity=hold[:n_img],
        loss="soft_l1",
        f_scale=1.0,
        x_scale="jac",
    )
    x_file = np.concatenate([fixed.x, x0[6 * V :]])
    rms_file = rms(x_file)
    sol = least_squares(
        residuals, x_file, jac_sparsity=sparsity, loss="soft_l1", f_scale=1.0, x_scale="jac", max_nfev=200
    )
    surveyed = corners_of(sol.x)
    # gauge: the surveyed corners best fitted to the file's (the task frame stays the file's)
    src = np.concatenate([surveyed[m] for m in observed])
    dst = np.concatenate([file_c[m] for m in observed])
    R, t = _kabsch(src, dst)
    markers = {m: task.markers[m].corners_s.copy() for m in task.markers}
    for m in observed:
        markers[m] = surveyed[m] @ R.T + t
    moved = {m: float(np.max(np.linalg.norm(markers[m] - task.markers[m].corners_s, axis=1)) * 1e3) for m in observed}
    fiducials: dict[str, Array] = {}
    for name, p in task.fiducials.items():
        p = np.asarray(p, dtype=np.float64)
        for m in observed:
            hit = np.flatnonzero(np.linalg.norm(task.markers[m].corners_s - p, axis=1) < 1e-9)
            if hit.size:
                fiducials[name] = markers[m][int(hit[0])].copy()
                break
        else:
            fiducials[name] = p.copy()
    return SurveyResult(
        task_name=task.name,
        markers=markers,
        fiducials=fiducials,
        observed=observed,
        views=V,
        rms_px=rms(sol.x),
        rms_px_file=rms_file,
        scale=1.0 + float(sol.x[-1]),
        moved_mm=moved,
    )
