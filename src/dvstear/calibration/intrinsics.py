"""Camera intrinsics, mono and stereo, from checkerboard or ChArUco views (Zhang's method, OpenCV).

Views come from image files or a live video source; each view's detected board is kept with its
reprojection error, views much worse than the others are rejected (and reported), and the result
says which were used.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.camera.model import CameraModel
from dvstear.errors import DvstearError
from dvstear.geometry.transforms import transform_from_rotation_translation

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = [
    "Board",
    "BoardView",
    "CalibrationError",
    "IntrinsicsResult",
    "StereoResult",
    "calibrate_mono",
    "calibrate_stereo",
    "detect_board",
    "rectify_stereo",
]


class CalibrationError(DvstearError):
    """Too few or too poor views, or inconsistent inputs to a calibration."""


#: OpenCV's published recipe (samples/python/calibrate.py, tests/test_calibration.py).
SUBPIX_WINDOW = (5, 5)
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.1)


@dataclass(frozen=True)
class Board:
    """A calibration target. ``kind`` is ``checkerboard`` (inner corners ``columns x rows``) or ``charuco``
    (``columns x rows`` squares, ``marker_m`` marker side, ``dictionary`` an OpenCV name)."""

    kind: str
    columns: int
    rows: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = "DICT_6X6_250"

    def __post_init__(self) -> None:
        if self.kind not in ("checkerboard", "charuco"):
            raise CalibrationError(f"board kind must be checkerboard or charuco, got {self.kind}")
        if not (np.isfinite(self.square_m) and np.isfinite(self.marker_m)):
            raise CalibrationError(
                f"the board's square and marker sizes must be numbers (got {self.square_m}, {self.marker_m})"
            )
        if self.columns < 2 or self.rows < 2 or self.square_m <= 0:
            raise CalibrationError("a board needs at least 2x2 corners and a positive square size")
        if self.kind == "charuco" and self.marker_m <= 0:
            raise CalibrationError("a ChArUco board needs its marker size: give --marker (the marker's side, metres)")
        if self.kind == "charuco" and not self.marker_m < self.square_m:
            raise CalibrationError(
                f"a ChArUco board's marker ({self.marker_m:g} m) must be smaller than its squares ({self.square_m:g} m)"
            )

    def check_metric(self) -> None:
        """Refuse sizes no endoscope target has, in metres (a result in metres is about to be written:
        a rig's stereo baseline); any unit is fine for intrinsics alone, or a baseline in squares."""
        for what, size in (("square", self.square_m), ("marker", self.marker_m)):
            if size > 0.3:
                raise CalibrationError(
                    f"a {what} of {size:g} m is larger than any endoscope calibration target: a rig is in "
                    f"metres (a {size:g} mm {what} is {size / 1000:g})"
                )

    @classmethod
    def parse(
        cls,
        text: str,
        square_m: float,
        kind: str = "checkerboard",
        marker_m: float = 0.0,
        dictionary: str = "DICT_6X6_250",
    ) -> Board:
        try:
            cols, rows = (int(v) for v in text.lower().split("x"))
        except ValueError:
            raise CalibrationError(f'board must look like 9x6, got "{text}"') from None
        return cls(kind, cols, rows, square_m, marker_m, dictionary)

    def object_points(self) -> Array:
        """Checkerboard inner corners (columns * rows, 3) in the board frame, OpenCV's order (metres)."""
        grid = np.zeros((self.rows * self.columns, 3))
        grid[:, :2] = np.mgrid[0 : self.columns, 0 : self.rows].T.reshape(-1, 2) * self.square_m
        return grid

    def charuco_board(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.columns, self.rows), self.square_m, self.marker_m, dictionary)


@dataclass(frozen=True)
class BoardView:
    """One detected board: image points (N, 2) and their board points (N, 3)."""

    name: str
    image_points: Array
    object_points: Array


def detect_board(gray: NDArray[np.uint8], board: Board, name: str = "") -> BoardView | None:
    """Find the board in a grey image; None when it is not (fully, for checkerboards) visible."""
    if board.kind == "checkerboard":
        ok, corners = cv2.findChessboardCorners(gray, (board.columns, board.rows))
        if not ok:
            return None
        corners = cv2.cornerSubPix(gray, corners, SUBPIX_WINDOW, (-1, -1), SUBPIX_CRITERIA)
        return BoardView(name, corners.reshape(-1, 2).astype(np.float64), board.object_points())
    detector = cv2.aruco.CharucoDetector(board.charuco_board())
    corners, ids, _, _ = detector.detectBoard(gray)
    if ids is None or len(ids) < 6:
        return None
    obj = board.charuco_board().getChessboardCorners()[ids.ravel()]
    return BoardView(name, corners.reshape(-1, 2).astype(np.float64), np.asarray(obj, dtype=np.float64))


@dataclass(frozen=True)
class IntrinsicsResult:
    """A calibrated camera and how well it fits: overall and per-view RMS reprojection error (px)."""

    camera: CameraModel
    rms_px: float
    per_view_rms_px: dict[str, float]
    used: list[str]
    rejected: dict[str, str]
    board_poses: dict[str, Array] = field(default_factory=dict)  # c_T_board per used view


def _per_view_errors(
    views: Sequence[BoardView], K: Array, D: Array, rvecs: Sequence[Array], tvecs: Sequence[Array]
) -> list[float]:
    out = []
    for v, r, t in zip(views, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(v.object_points, r, t, K, D)
        out.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - v.image_points) ** 2, axis=1)))))
    return out


def tutorial_reprojection_error(per_view_rms_px: Sequence[float], points_per_view: int) -> float:
    """The "mean reprojection error" of OpenCV's calibration tutorial, which the paper's code prints
    (its Table II): per view, the L2 norm of all residuals divided by the number of points, then
    the mean over views. That is each view's RMS over the square root of its point count (RMS / 8
    for the paper's 8 x 8 board), not an RMS: it shrinks with a bigger board, so compare RMS with
    RMS (the paper's 0.027 px is 0.22 px RMS) and give this figure only beside the paper's."""
    if points_per_view < 1 or not len(per_view_rms_px):
        raise ValueError("need views and points")
    return float(np.mean(np.asarray(per_view_rms_px, dtype=np.float64)) / np.sqrt(points_per_view))


def calibrate_mono(
    views: Sequence[BoardView],
    image_size: tuple[int, int],
    name: str = "camera",
    flags: int = 0,
    reject_factor: float = 3.0,
    min_views: int = 3,
) -> IntrinsicsResult:
    """Calibrate one camera from board views (OpenCV ``calibrateCamera``, Zhang's method).

    Views whose RMS error exceeds ``reject_factor`` times the median (and 0.5 px) are dropped and
    the calibration is redone; the result lists them with the reason.
    """
    kept = [v for v in views if len(v.image_points) >= 6]
    rejected = {v.name: "fewer than 6 corners" for v in views if len(v.image_points) < 6}
    for _ in range(3):
        if len(kept) < min_views:
            raise CalibrationError(f"only {len(kept)} usable views of the board; at least {min_views} are needed")
        obj = [v.object_points.astype(np.float32) for v in kept]
        img = [v.image_points.astype(np.float32) for v in kept]
        rms, K, D, rvecs, tvecs = cv2.calibrateCamera(obj, img, image_size, None, None, flags=flags)
        errors = _per_view_errors(kept, K, D, rvecs, tvecs)
        limit = max(reject_factor * float(np.median(errors)), 0.5)
        bad = [i for i, e in enumerate(errors) if e > limit]
        if not bad or len(kept) - len(bad) < min_views:
            break
        for i in bad:
            rejected[kept[i].name] = f"reprojection error {errors[i]:.2f} px > {limit:.2f} px"
            log.info("rejecting view %s (%.2f px)", kept[i].name, errors[i])
        kept = [v for i, v in enumerate(kept) if i not in bad]
    camera = CameraModel(image_size[0], image_size[1], K, D.ravel(), name=name)
    poses = {
        v.name: transform_from_rotation_translation(cv2.Rodrigues(r)[0], t.ravel())
        for v, r, t in zip(kept, rvecs, tvecs, strict=True)
    }
    return IntrinsicsResult(
        camera,
        float(rms),
        {v.name: e for v, e in zip(kept, errors, strict=True)},
        [v.name for v in kept],
        rejected,
        poses,
    )


@dataclass(frozen=True)
class StereoResult:
    left: IntrinsicsResult
    right: IntrinsicsResult
    lc_T_rc: Array
    rms_px: float
    pairs: list[str]

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.lc_T_rc[:3, 3]))


def rectify_stereo(left: CameraModel, right: CameraModel, lc_T_rc: ArrayLike) -> tuple[CameraModel, CameraModel]:
    """Both cameras with the rectification ``R`` and rectified projection ``P`` of a stereo pair.

    As ROS's ``camera_calibration`` writes them for a stereo rig (``cv2.stereoRectify`` with zero
    disparity at infinity and alpha 0): ``R`` rotates each camera's frame into the common rectified
    frame, ``P = [K' | t]`` with ``t = 0`` for the left eye and ``Tx = -fx' * baseline`` (metres) for
    the right one, so ``stereo_image_proc`` and the dVRK's video stack can rectify and triangulate.
    """
    if left.size != right.size:
        raise CalibrationError(f"the eyes differ in size ({left.size} and {right.size})")
    rc_T_lc = np.linalg.inv(np.asarray(lc_T_rc, dtype=np.float64))
    R1, R2, P1, P2, *_ = cv2.stereoRectify(
        left.K,
        left.D,
        right.K,
        right.D,
        left.size,
        np.ascontiguousarray(rc_T_lc[:3, :3]),
        np.ascontiguousarray(rc_T_lc[:3, 3]).reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY,
        alpha=0.0,
    )
    return (
        CameraModel(left.width, left.height, left.K, left.D, R1, P1, left.name),
        CameraModel(right.width, right.height, right.K, right.D, R2, P2, right.name),
    )


def calibrate_stereo(
    left_views: Sequence[BoardView],
    right_views: Sequence[BoardView],
    image_size: tuple[int, int],
    flags: int = 0,
) -> StereoResult:
    """Calibrate both cameras, then their relative pose from the views seen by both (``stereoCalibrate``).

    Views are paired by name (give a pair the same name in both lists).
    """
    left = calibrate_mono(left_views, image_size, "left", flags)
    right = calibrate_mono(right_views, image_size, "right", flags)
    by_name = {v.name: v for v in right_views}
    pairs = [
        (lv, by_name[lv.name])
        for lv in left_views
        if lv.name in by_name and lv.name in left.used and lv.name in right.used
    ]
    pairs = [
        (a, b)
        for a, b in pairs
        if len(a.image_points) == len(b.image_points) and np.array_equal(a.object_points, b.object_points)
    ]
    if len(pairs) < 3:
        raise CalibrationError(f"only {len(pairs)} views show the board to both cameras; at least 3 are needed")
    obj = [a.object_points.astype(np.float32) for a, _ in pairs]
    img_l = [a.image_points.astype(np.float32) for a, _ in pairs]
    img_r = [b.image_points.astype(np.float32) for _, b in pairs]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-6)
    rms, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(
        obj,
        img_l,
        img_r,
        left.camera.K,
        left.camera.D,
        right.camera.K,
        right.camera.D,
        image_size,
        criteria=crit,
        flags=cv2.CALIB_FIX_INTRINSIC,
    )
    # OpenCV's (R, T) maps left-camera points into the right camera: rc_T_lc.
    rc_T_lc = transform_from_rotation_translation(R, T.ravel())
    lc_T_rc = np.asarray(np.linalg.inv(rc_T_lc), dtype=np.float64)
    return StereoResult(left, right, lc_T_rc, float(rms), [a.name for a, _ in pairs])
