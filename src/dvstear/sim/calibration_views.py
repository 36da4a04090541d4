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
from dvstear.sim.twin import DVRKTwin
from dvstear.sources.base import Clock, StereoFrame, VideoSource

Array = NDArray[np.float64]

__all__ = ["BoardSpec", "BoardVideoSource", "CalibrationView", "board_poses", "calibration_views"]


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


def random_board_pose(rng: np.random.Generator, camera: CameraModel, spread_x: float, spread_y: float) -> Array:
    """A board 6 to 11 cm in front of ``camera``, tilted up to 35 deg and turned up to 25 deg, its centre
    within ``spread_x`` / ``spread_y`` of the half field of view at that distance."""
    pose = np.eye(4)
    tilt = rng.uniform(-35.0, 35.0, 2)
    pose[:3, :3] = Rotation.from_euler("xyz", [tilt[0], tilt[1], rng.uniform(-25.0, 25.0)], degrees=True).as_matrix()
    z = rng.uniform(0.06, 0.11)
    half_w, half_h = camera.width / camera.fx * z / 2, camera.height / camera.fy * z / 2
    pose[:3, 3] = [rng.uniform(-spread_x, spread_x) * half_w, rng.uniform(-spread_y, spread_y) * half_h, z]
    return pose


def board_poses(rng: np.random.Generator, n: int, board: BoardSpec, camera: CameraModel) -> list[Array]:
    """``n`` varied board poses in the left camera frame, all corners inside the image."""
    poses: list[Array] = []
    pts = board.board_points()
    while len(poses) < n:
        pose = random_board_pose(rng, camera, 0.55, 0.5)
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


class BoardVideoSource(VideoSource):
    """The twin's endoscope watching a checkerboard that an assistant holds still, then moves to the next
    pose (:func:`board_poses`, both eyes seeing all of it), as a live video: the input of the live
    camera calibration (``dvstear calibrate collect camera --source sim``, the app's wizard).

    Each pose is held ``hold_s`` and the board moves to the next over ``move_s`` (frames during a
    move show it in between). The clock is the twin's sources' clock (simulated or live).
    """

    def __init__(
        self,
        twin: DVRKTwin,
        clock: Clock,
        board: BoardSpec | None = None,
        poses: int = 40,
        rate_hz: float = 15.0,
        hold_s: float = 0.6,
        move_s: float = 0.4,
        seed: int = 0,
    ) -> None:
        self.twin, self._clock, self.rate_hz = twin, clock, float(rate_hz)
        self.board = board or BoardSpec()
        self.hold_ns, self.move_ns = int(hold_s * 1e9), int(move_s * 1e9)
        self._stereo = twin.endoscope.stereo()
        self._renderer: EndoscopeRenderer | None = None
        self._texture = self.board.texture()
        self.poses = self._tour(np.random.default_rng([seed, 5]), poses)
        self._t0 = 0
        self._index = 0

    def _tour(self, rng: np.random.Generator, n: int, grid: tuple[int, int] = (8, 6)) -> list[Array]:
        """``n`` poses as an assistant who covers the image shows them: drawn all over the field of view
        (tilted up to 35 deg, the whole board in both eyes), each next one the candidate that puts
        corners in the most cells not yet covered (then at random once all are)."""
        left, right, lc_T_rc = self._stereo.left, self._stereo.right, self._stereo.lc_T_rc
        pts = self.board.board_points()
        rc_T_lc = np.linalg.inv(lc_T_rc)
        candidates: list[tuple[Array, set[tuple[int, int]]]] = []
        for _ in range(200 * n):
            if len(candidates) >= 12 * n:
                break
            pose = random_board_pose(rng, left, 0.9, 0.9)
            uv = left.project_from(pose, pts)
            if not (
                np.all(left.in_image(uv, margin=15.0))
                and np.all(right.in_image(right.project_from(rc_T_lc @ pose, pts), margin=15.0))
            ):
                continue
            cells = {(int(u / left.width * grid[0]), int(v / left.height * grid[1])) for u, v in uv}
            candidates.append((pose, cells))
        chosen: list[Array] = []
        covered: set[tuple[int, int]] = set()
        while candidates and len(chosen) < n:
            gains = [len(c - covered) for _, c in candidates]
            k = int(np.argmax(gains)) if max(gains) > 0 else int(rng.integers(len(candidates)))
            pose, cells = candidates.pop(k)
            chosen.append(pose)
            covered |= cells
        return chosen

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def cameras(self) -> tuple[CameraModel, CameraModel]:
        return (self._stereo.left, self._stereo.right)

    @property
    def exhausted(self) -> bool:
        return self._clock.now_ns() > self._t0 + len(self.poses) * (self.hold_ns + self.move_ns)

    def start(self) -> None:
        if self._renderer is None:
            self._renderer = EndoscopeRenderer(self.twin)
        self._t0 = self._clock.now_ns()
        self._index = 0

    def stop(self) -> None:
        if self._renderer is not None:
            self._renderer.release()
            self._renderer = None

    def pose_at(self, stamp_ns: int) -> Array:
        """Where the board is (``lc_T_board``) at ``stamp_ns``: held, or between two poses."""
        from dvstear.geometry.interpolation import interpolate_pose

        cycle = self.hold_ns + self.move_ns
        k, into = divmod(max(0, stamp_ns - self._t0), cycle)
        k = min(int(k), len(self.poses) - 1)
        if into <= self.hold_ns or k + 1 >= len(self.poses):
            return self.poses[k]
        return interpolate_pose(self.poses[k], self.poses[k + 1], (into - self.hold_ns) / self.move_ns)

    def read(self, timeout_s: float = 0.5) -> StereoFrame | None:
        if self._renderer is None:
            self.start()
        assert self._renderer is not None
        if self._clock.live:  # the newest frame, as a live camera's subscriber sees it
            self._index = max(self._index, int((self._clock.now_ns() - self._t0) * self.rate_hz // 1_000_000_000))
        stamp = self._t0 + round(self._index * 1e9 / self.rate_hz)
        if self.exhausted or not self._clock.wait_until(stamp, timeout_s):
            return None
        left, right = self._renderer.render_target(
            self.pose_at(stamp), self._texture, self.board.size_m, frame_index=self._index
        )
        self._index += 1
        return StereoFrame(stamp, left, right, self._stereo.left, self._stereo.right, self._index, owned=True)

    def drop_until(self, stamp_ns: int) -> None:
        self._index = max(self._index, int(-(-(stamp_ns - self._t0) * self.rate_hz // 1_000_000_000)))
