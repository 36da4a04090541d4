"""Calibration views from the twin's endoscope: a checkerboard or ChArUco board at random poses.

Board frame: origin at the board's centre, x along the columns, y along the rows (towards the top
of the printed image), z out of the printed face. ``board_points`` gives the inner-corner
positions in that frame in OpenCV's detection order, so tests can compare estimates with truth.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dvstear.camera.model import CameraModel
from dvstear.sim.render import EndoscopeRenderer, checkerboard_texture

Array = NDArray[np.float64]

__all__ = ["BoardSpec", "CalibrationView", "board_poses", "calibration_views"]


@dataclass(frozen=True)
class BoardSpec:
    """A checkerboard with ``columns x rows`` inner corners and ``square_m`` squares."""

    columns: int = 9
    rows: int = 6
    square_m: float = 0.003
    margin_squares: float = 1.0

    @property
    def size_m(self) -> tuple[float, float]:
        return (
            (self.columns + 1 + 2 * self.margin_squares) * self.square_m,
            (self.rows + 1 + 2 * self.margin_squares) * self.square_m,
        )

    def texture(self, square_px: int = 48) -> NDArray[np.uint8]:
        return checkerboard_texture(self.columns, self.rows, square_px, self.margin_squares)

    def board_points(self) -> Array:
        """Inner corners (columns * rows, 3) in the board frame, row by row from the top-left."""
        xs = (np.arange(self.columns) - (self.columns - 1) / 2) * self.square_m
        ys = -(np.arange(self.rows) - (self.rows - 1) / 2) * self.square_m
        return np.array([[x, y, 0.0] for y in ys for x in xs])


@dataclass(frozen=True)
class CalibrationView:
    index: int
    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    lc_T_board: Array


def board_poses(rng: np.random.Generator, n: int, board: BoardSpec, camera: CameraModel) -> list[Array]:
    """``n`` varied board poses in the left camera frame, all corners inside the image."""
    poses: list[Array] = []
    pts = board.board_points()
    while len(poses) < n:
        pose = np.eye(4)
        tilt = rng.uniform(-35.0, 35.0, 2)
        pose[:3, :3] = Rotation.from_euler(
            "xyz", [tilt[0], tilt[1], rng.uniform(-25.0, 25.0)], degrees=True
        ).as_matrix()
        z = rng.uniform(0.06, 0.11)
        half_w, half_h = camera.width / camera.fx * z / 2, camera.height / camera.fy * z / 2
        pose[:3, 3] = [rng.uniform(-0.55, 0.55) * half_w, rng.uniform(-0.5, 0.5) * half_h, z]
        uv = camera.project_from(pose, pts)
        if np.all(camera.in_image(uv, margin=15.0)):
            poses.append(pose)
    return poses


def calibration_views(
    renderer: EndoscopeRenderer, board: BoardSpec, n: int, seed: int = 0
) -> Iterator[CalibrationView]:
    """Render ``n`` stereo views of the board (both eyes see it; poses from :func:`board_poses`)."""
    rng = np.random.default_rng(seed)
    texture = board.texture()
    right = renderer.stereo.right
    lc_T_rc = renderer.stereo.lc_T_rc
    pts = board.board_points()
    count = 0
    for pose in board_poses(rng, 4 * n, board, renderer.stereo.left):
        uv_r = right.project_from(np.linalg.inv(lc_T_rc) @ pose, pts)
        if not np.all(right.in_image(uv_r, margin=15.0)):
            continue
        left_img, right_img = renderer.render_target(pose, texture, board.size_m, frame_index=count)
        yield CalibrationView(count, left_img, right_img, pose)
        count += 1
        if count == n:
            return


def find_corners(image: NDArray[np.uint8], board: BoardSpec) -> Array | None:
    """Sub-pixel inner corners (N, 2) of the board in an RGB image, or None."""
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    ok, corners = cv2.findChessboardCorners(gray, (board.columns, board.rows))
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)
    return np.asarray(corners, dtype=np.float64).reshape(-1, 2)
