"""Pinhole + distortion camera model (OpenCV's ``plumb_bob`` / 5-coefficient model).

Camera frames use the OpenCV optical convention: x right, y down, z forward. Pixel coordinates
have the centre of the top-left pixel at (0, 0), as in OpenCV. Lengths in metres.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.errors import DvstearError
from dvstear.geometry.transforms import check_transform, transform_points

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = ["CameraError", "CameraModel", "StereoCamera", "for_video"]


class CameraError(DvstearError):
    """Invalid camera parameters or a projection that cannot be made."""


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of one camera.

    Attributes
    ----------
    width, height : int
        Image size in pixels.
    K : ndarray, shape (3, 3)
        Camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
    D : ndarray, shape (5,) or (8,)
        Distortion coefficients ``k1, k2, p1, p2, k3[, k4, k5, k6]`` (OpenCV order).
    R, P : ndarray
        Rectification rotation (3, 3) and projection matrix (3, 4) as in ROS ``CameraInfo``.
        For an unrectified camera, ``R = I`` and ``P = [K | 0]``.
    name : str
        Camera name (``left``, ``right``), as in the ROS calibration file.
    """

    width: int
    height: int
    K: Array
    D: Array
    R: Array = field(default_factory=lambda: np.eye(3))
    P: Array | None = None
    name: str = "camera"

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        D = np.asarray(self.D, dtype=np.float64).reshape(-1)
        if self.width <= 0 or self.height <= 0:
            raise CameraError(f"camera {self.name}: image size must be positive, got {self.width}x{self.height}")
        if not (np.isfinite(K).all() and np.isfinite(D).all()):
            raise CameraError(f"camera {self.name}: intrinsics contain NaN or infinite values")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1.0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0:
            raise CameraError(f"camera {self.name}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        if D.size not in (4, 5, 8, 12, 14):
            raise CameraError(f"camera {self.name}: expected 4, 5, 8, 12 or 14 distortion coefficients, got {D.size}")
        P = np.hstack([K, np.zeros((3, 1))]) if self.P is None else np.asarray(self.P, dtype=np.float64).reshape(3, 4)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", D)
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "P", P)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels, as OpenCV takes it."""
        return (self.width, self.height)

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same lens at another resolution (intrinsics scaled; distortion is resolution-free)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        # pixel centres: OpenCV's cx refers to pixel centres at integer coordinates
        K[0, 2] = (self.cx + 0.5) * sx - 0.5
        K[1, 2] = (self.cy + 0.5) * sy - 0.5
        P0 = np.asarray(self.P)  # the rectified projection, scaled the same way (Tx = -fx' B scales with fx')
        P = P0.copy()
        P[0, :] *= sx
        P[1, :] *= sy
        P[0, 2] = (P0[0, 2] + 0.5) * sx - 0.5
        P[1, 2] = (P0[1, 2] + 0.5) * sy - 0.5
        return CameraModel(width, height, K, self.D.copy(), self.R.copy(), P, self.name)

    def project(self, p_c: ArrayLike) -> Array:
        """Pixel coordinates (N, 2) of points ``p_c`` (N, 3) in this camera's frame (metres).

        Points behind the camera (z <= 0) give NaN.
        """
        pts = np.asarray(p_c, dtype=np.float64).reshape(-1, 3)
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.D)
        out = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        out[pts[:, 2] <= 0.0] = np.nan
        return out

    def project_from(self, c_T_x: ArrayLike, p_x: ArrayLike) -> Array:
        """Pixel coordinates of points given in frame ``x``, with ``c_T_x`` the pose of ``x`` in the camera."""
        T = check_transform(c_T_x, name="c_T_x")
        pts = np.asarray(p_x, dtype=np.float64).reshape(-1, 3)
        return self.project(transform_points(T, pts))

    def undistort_pixels(self, uv: ArrayLike) -> Array:
        """Normalised image coordinates (N, 2) (x/z, y/z) of distorted pixel coordinates (N, 2)."""
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        # OpenCV's default of 5 iterations leaves ~1e-5 (0.01 px) with endoscope distortion
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)
        xy = cv2.undistortPoints(pts, self.K, self.D, R=None, P=None, criteria=crit)
        return np.asarray(xy, dtype=np.float64).reshape(-1, 2)

    def in_image(self, uv: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return (
            np.isfinite(pts).all(axis=1)
            & (pts[:, 0] >= -0.5 + margin)
            & (pts[:, 0] <= self.width - 0.5 - margin)
            & (pts[:, 1] >= -0.5 + margin)
            & (pts[:, 1] <= self.height - 0.5 - margin)
        )


@dataclass(frozen=True)
class StereoCamera:
    """Left and right cameras and the pose of the right camera in the left one (``lc_T_rc``)."""

    left: CameraModel
    right: CameraModel
    lc_T_rc: Array

    def __post_init__(self) -> None:
        object.__setattr__(self, "lc_T_rc", check_transform(self.lc_T_rc, name="lc_T_rc"))

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.lc_T_rc[:3, 3]))

    def scaled(self, width: int, height: int) -> StereoCamera:
        return StereoCamera(self.left.scaled(width, height), self.right.scaled(width, height), self.lc_T_rc)


#: aspect ratios that differ by more than this are another camera mode or a crop, not a scale
_ASPECT_TOLERANCE = 0.01
_said: set[tuple[tuple[int, int], tuple[int, int]]] = set()


def for_video(cameras: tuple[CameraModel, CameraModel], size: tuple[int, int]) -> tuple[CameraModel, CameraModel]:
    """The stereo pair's intrinsics for video frames of ``size`` (width, height).

    The same size: as they are. The same aspect ratio (a camera that streams scaled down, the
    twin rendering smaller): scaled, and said once per pair of sizes. Another aspect ratio: refused
    (:class:`CameraError`): a camera mode that crops, or a calibration of another camera; scaling
    it would give intrinsics that are wrong everywhere but the centre.
    """
    w, h = int(size[0]), int(size[1])
    cw, ch = cameras[0].size
    if (cw, ch) == (w, h):
        return cameras
    if abs((w / h) / (cw / ch) - 1.0) > _ASPECT_TOLERANCE:
        raise CameraError(
            f"the camera calibration is for {cw}x{ch} images, the video is {w}x{h} (another aspect ratio: a "
            "cropping camera mode, or the calibration of another camera); calibrate at the video's resolution"
        )
    if ((cw, ch), (w, h)) not in _said:
        _said.add(((cw, ch), (w, h)))
        log.warning("the camera calibration is for %dx%d images, the video is %dx%d: intrinsics scaled", cw, ch, w, h)
    return (cameras[0].scaled(w, h), cameras[1].scaled(w, h))
