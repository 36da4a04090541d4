"""Scene registration, the paper's Algorithm 1: ``c_T_s`` of the task from pooled ArUco corners.

Over ``N_frame`` frames (default 10) the corners of known markers are pooled with their task-frame
positions (the lookup table WP); with at least ``N_detect`` marker detections (default 10) the pose
is solved with PnP inside MAGSAC (OpenCV's USAC), refined by Levenberg-Marquardt on the inliers,
and checked:

- the inlier reprojection error must be small (``max_rms_px``);
- every frame must agree with the pooled pose (its own RMS error under ``max_frame_rms_px``);
- every inlier marker must face the camera (a flipped PnP solution puts them facing away);
- when all inlier points are coplanar (one marker, or a flat board), the two poses of the planar
  ambiguity are compared and the pose is refused when they fit about equally well.

One marker seen over the frames suffices when its perspective tells the two poses apart.

:func:`register_stereo` goes beyond the paper: Algorithm 1 in each eye, then one pose refined on
both eyes' corners through the stereo calibration. One eye often sees only a few markers at the edge
of its view (three markers seen by the left eye gave 2.4 mm / 4.3 deg on the twin where the joint
fit with the right eye's five gave 0.33 mm / 0.9 deg), and two views of the same corners pin the
depth and the tilt that one view leaves loose.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.geometry.transforms import transform_from_rotation_translation
from dvstear.registration.aruco import Detection, RegistrationError
from dvstear.tasks.definition import TaskDefinition

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = ["N_DETECT", "N_FRAME", "RegistrationResult", "register_scene", "register_stereo"]

#: The paper's defaults (Algorithm 1).
N_FRAME = 10
N_DETECT = 10


@dataclass(frozen=True)
class RegistrationResult:
    """``c_T_s`` for one camera and its quality."""

    c_T_s: Array
    inliers: int
    correspondences: int
    n_detect: int
    frames: int
    rms_px: float
    marker_ids: list[int]
    per_frame_median_px: list[float] = field(default_factory=list)  # median corner error per frame
    ambiguity_ratio: float | None = None  # planar case: error of the other pose / error of this one
    #: refined on both eyes' corners (:func:`register_stereo`); False: this eye's own (Algorithm 1)
    stereo: bool = False


def _pose(rvec: Array, tvec: Array) -> Array:
    return transform_from_rotation_translation(
        cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0], np.asarray(tvec).ravel()
    )


def _rms(obj: Array, img: Array, rvec: Array, tvec: Array, camera: CameraModel) -> float:
    proj, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.D)
    return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1)))) if len(obj) else 0.0


def register_scene(
    detections: Sequence[Detection],
    task: TaskDefinition,
    camera: CameraModel,
    n_detect: int = N_DETECT,
    threshold_px: float = 3.0,
    max_rms_px: float = 2.0,
    max_frame_rms_px: float = 4.0,
    min_ambiguity_ratio: float = 1.5,
) -> RegistrationResult:
    """Algorithm 1 on ``detections`` (one per frame) of one camera."""
    obj_list, img_list, frame_of, marker_of = [], [], [], []
    count = 0
    for f, det in enumerate(detections):
        for mid, corners in det.as_dict().items():
            if mid not in task.markers:  # Algorithm 1: keep known ids only
                continue
            count += 1
            obj_list.append(task.markers[mid].corners_s)
            img_list.append(corners)
            frame_of += [f] * 4
            marker_of += [mid] * 4
    if count < n_detect:
        raise RegistrationError(
            f"only {count} detections of the task's markers in {len(detections)} frames (need {n_detect}); "
            "check that the markers are in view and lit, or use more frames"
        )
    obj = np.concatenate(obj_list).astype(np.float64)
    img = np.concatenate(img_list).astype(np.float64)
    frames = np.array(frame_of)
    markers = np.array(marker_of)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        obj,
        img,
        camera.K,
        camera.D,
        iterationsCount=2000,
        reprojectionError=threshold_px,
        confidence=0.9999,
        flags=cv2.USAC_MAGSAC,
    )
    if not ok or inl is None or len(inl) < 4:
        raise RegistrationError("PnP found no consistent pose among the detected markers")
    idx = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(obj[idx], img[idx], camera.K, camera.D, rvec, tvec)
    rms = _rms(obj[idx], img[idx], rvec, tvec, camera)
    if rms > max_rms_px:
        raise RegistrationError(f"registration reprojection error {rms:.2f} px exceeds {max_rms_px} px")
    c_T_s = _pose(rvec, tvec)
    inlier_markers = sorted({int(m) for m in markers[idx]})
    # Every marker that supports the pose must face the camera.
    for mid in inlier_markers:
        marker = task.markers[mid]
        n_c = c_T_s[:3, :3] @ marker.normal_s
        center_c = c_T_s[:3, :3] @ marker.center_s + c_T_s[:3, 3]
        if n_c @ center_c >= 0.0:
            raise RegistrationError(f"marker {mid} would face away from the camera: PnP flipped; not using this pose")
    # Every frame must agree with the pooled pose: the median error of all its corners (inliers or
    # not: a frame whose corners were all rejected is exactly the one that moved).
    proj, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.D)
    err = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
    per_frame: dict[int, float] = {}
    for f in range(len(detections)):
        sel = frames == f
        if np.any(sel):
            per_frame[f] = float(np.median(err[sel]))
    worst = max(per_frame, key=per_frame.__getitem__, default=None)
    if worst is not None and per_frame[worst] > max_frame_rms_px:
        seen = sorted({int(m) for m in markers[frames == worst]})
        raise RegistrationError(
            f"frames disagree: one frame's median error with the pooled pose is {per_frame[worst]:.2f} px "
            f"(> {max_frame_rms_px} px; frame {worst + 1} of {len(detections)}, markers {seen}); the camera or "
            "the task moved during registration?"
        )
    second = _planar_second_solution_px(obj[idx], img[idx], camera)
    ratio = None if second is None else second / max(rms, 1e-9)
    # coplanar points: refuse when the other pose of the planar ambiguity also fits the corners
    if second is not None and second < max(min_ambiguity_ratio * rms, 0.25):
        raise RegistrationError(
            f"the markers in view are coplanar and two poses fit them almost equally (error ratio {ratio:.2f}); "
            "bring a marker at another height into view, or view the markers more obliquely"
        )
    return RegistrationResult(
        c_T_s=c_T_s,
        inliers=int(idx.size),
        correspondences=int(obj.shape[0]),
        n_detect=count,
        frames=len(detections),
        rms_px=rms,
        marker_ids=inlier_markers,
        per_frame_median_px=list(per_frame.values()),
        ambiguity_ratio=ratio,
    )


def _planar_second_solution_px(obj: Array, img: Array, camera: CameraModel) -> float | None:
    """For coplanar points, the RMS error (px) of the worse of IPPE's two poses; None if not coplanar."""
    centred = obj - obj.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    if s[2] > 1e-4 * max(s[0], 1e-12):
        return None  # not coplanar: PnP is unambiguous
    # express the points in their plane (z = 0) for IPPE, which returns both solutions
    flat = centred @ vt.T
    flat[:, 2] = 0.0
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(flat, img, camera.K, camera.D, flags=cv2.SOLVEPNP_IPPE)
    if n < 2:
        return float("inf")
    return max(_rms(flat, img, r, t, camera) for r, t in zip(rvecs, tvecs, strict=True))


def _corners(detections: Sequence[Detection], task: TaskDefinition) -> tuple[Array, Array, Array, Array]:
    """Pooled (task points, image points, frame index, marker id) of the known markers' corners."""
    obj, img, frame, marker = [], [], [], []
    for f, det in enumerate(detections):
        for mid, corners in det.as_dict().items():
            if mid in task.markers:
                obj.append(task.markers[mid].corners_s)
                img.append(corners)
                frame += [f] * 4
                marker += [mid] * 4
    if not obj:
        return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    return (
        np.concatenate(obj).astype(np.float64),
        np.concatenate(img).astype(np.float64),
        np.array(frame),
        np.array(marker),
    )


def _project(camera: CameraModel, c_T_s: Array, obj: Array) -> Array:
    if len(obj) == 0:
        return np.zeros((0, 2))
    rvec = cv2.Rodrigues(np.ascontiguousarray(c_T_s[:3, :3]))[0]
    proj, _ = cv2.projectPoints(obj, rvec, np.ascontiguousarray(c_T_s[:3, 3]), camera.K, camera.D)
    return proj.reshape(-1, 2)


def register_stereo(
    left: Sequence[Detection],
    right: Sequence[Detection],
    task: TaskDefinition,
    cameras: tuple[CameraModel, CameraModel],
    lc_T_rc: Array,
    n_detect: int = N_DETECT,
    threshold_px: float = 3.0,
    max_rms_px: float = 2.0,
    max_frame_rms_px: float = 4.0,
) -> tuple[RegistrationResult, RegistrationResult]:
    """One task pose for both eyes: Algorithm 1 in each, then refined on both eyes' corners.

    ``left`` and ``right`` are the detections of the same frames; ``lc_T_rc`` the stereo calibration.
    An eye whose own registration fails (too few markers, ambiguous) still lends its corners to the
    other's pose; both failing raises the left eye's error. The refinement is a robust
    (soft-L1, 1 px) least-squares fit of the six pose parameters (scipy's ``least_squares``:
    OpenCV has no PnP over several cameras), then the corners within ``threshold_px`` in either
    eye are the inliers of a last plain fit. Returns (left, right) results with
    ``right.c_T_s = rc_T_lc @ left.c_T_s``.
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    rc_T_lc = np.linalg.inv(np.asarray(lc_T_rc, dtype=np.float64))
    results: list[RegistrationResult | None] = []
    errors: list[RegistrationError] = []
    for dets, cam in ((left, cameras[0]), (right, cameras[1])):
        try:
            results.append(register_scene(dets, task, cam, n_detect, threshold_px, max_rms_px, max_frame_rms_px))
        except RegistrationError as exc:
            results.append(None)
            errors.append(exc)
    if results[0] is None and results[1] is None:
        raise errors[0]
    # start from the eye that saw more of the task
    start_l = [r.c_T_s if i == 0 else _left_of(r.c_T_s, rc_T_lc) for i, r in enumerate(results) if r is not None]
    counts = [r.inliers for r in results if r is not None]
    T0 = start_l[int(np.argmax(counts))]
    data = [_corners(left, task), _corners(right, task)]
    eyes = ((cameras[0], np.eye(4)), (cameras[1], rc_T_lc))

    def pose(x: Array) -> Array:
        return transform_from_rotation_translation(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:])

    def fit(x0: Array, keep: list[NDArray[np.bool_]], loss: str) -> Array:
        def residuals(x: Array) -> Array:
            T = pose(x)
            parts = [
                (_project(cam, e_T_l @ T, d[0][k]) - d[1][k]).ravel()
                for (cam, e_T_l), d, k in zip(eyes, data, keep, strict=True)
                if k.any()
            ]
            return np.concatenate(parts)

        return np.asarray(least_squares(residuals, x0, loss=loss, f_scale=1.0, x_scale="jac").x)

    x = np.r_[Rotation.from_matrix(T0[:3, :3]).as_rotvec(), T0[:3, 3]]
    x = fit(x, [np.ones(len(d[0]), dtype=bool) for d in data], "soft_l1")
    errs = [
        np.linalg.norm(_project(cam, e_T_l @ pose(x), d[0]) - d[1], axis=1)
        for (cam, e_T_l), d in zip(eyes, data, strict=True)
    ]
    keep = [e < threshold_px for e in errs]
    if sum(int(k.sum()) for k in keep) < 4:
        raise RegistrationError("the two eyes' corners agree on no pose (fewer than 4 within the threshold)")
    x = fit(x, keep, "linear")
    l_T_s = pose(x)
    out = []
    for i, ((cam, e_T_l), d, k) in enumerate(zip(eyes, data, keep, strict=True)):
        c_T_s = e_T_l @ l_T_s
        obj, img, frames, markers = d
        err = np.linalg.norm(_project(cam, c_T_s, obj) - img, axis=1) if len(obj) else np.zeros(0)
        rms = float(np.sqrt(np.mean(err[k] ** 2))) if k.any() else 0.0
        if rms > max_rms_px:
            eye = ("left", "right")[i]
            raise RegistrationError(
                f"stereo registration: the {eye} eye's reprojection error {rms:.2f} px exceeds {max_rms_px} px"
            )
        per_frame = [float(np.median(err[frames == f])) for f in range(len((left, right)[i])) if np.any(frames == f)]
        if per_frame and max(per_frame) > max_frame_rms_px:
            raise RegistrationError(
                f"frames disagree: one frame's median error with the stereo pose is {max(per_frame):.2f} px "
                f"(> {max_frame_rms_px} px); the camera or the task moved during registration?"
            )
        ids = sorted({int(m) for m in markers[k]})
        for mid in ids:
            marker = task.markers[mid]
            n_c = c_T_s[:3, :3] @ marker.normal_s
            if n_c @ (c_T_s[:3, :3] @ marker.center_s + c_T_s[:3, 3]) >= 0.0:
                raise RegistrationError(f"marker {mid} would face away from the camera: not using this pose")
        own = results[i]
        out.append(
            RegistrationResult(
                c_T_s=c_T_s,
                inliers=int(k.sum()),
                correspondences=len(obj),
                n_detect=len(obj) // 4,
                frames=len((left, right)[i]),
                rms_px=rms,
                marker_ids=ids,
                per_frame_median_px=per_frame,
                ambiguity_ratio=None if own is None else own.ambiguity_ratio,
                stereo=True,
            )
        )
    return out[0], out[1]


def _left_of(rc_T_s: Array, rc_T_lc: Array) -> Array:
    """The left camera's ``lc_T_s`` from the right camera's ``rc_T_s``."""
    return np.asarray(np.linalg.inv(rc_T_lc) @ rc_T_s, dtype=np.float64)
