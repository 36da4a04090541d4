"""Camera calibration on real reference data (../shared/data/real), against OpenCV's published results."""

from __future__ import annotations

import glob

import cv2
import numpy as np
import pytest

from dvstear.calibration.intrinsics import Board, CalibrationError, calibrate_mono, calibrate_stereo, detect_board
from dvstear.camera.io import read_camera, read_opencv_camera, read_ros_camera, write_ros_camera
from tests.conftest import shared_data

# OpenCV's modules/python/test/test_calibration.py (see the data set's SOURCE.txt)
PUBLISHED_RMS = 0.196334638034
PUBLISHED_K = np.array([[532.80992189, 0, 342.4952186], [0, 532.93346422, 233.8879292], [0, 0, 1]])


def _views(pattern: str, board: Board, key=lambda p: p):
    out = []
    for p in sorted(glob.glob(pattern)):
        v = detect_board(cv2.imread(p, cv2.IMREAD_GRAYSCALE), board, key(p))
        assert v is not None, p
        out.append(v)
    return out


def test_opencv_stereo_chessboard_left_recipe():
    root = shared_data("real", "opencv_stereo_chessboard")
    board = Board("checkerboard", 9, 6, 0.025)
    views = _views(str(root / "left*.jpg"), board)
    assert len(views) == 13
    result = calibrate_mono(views, (640, 480), reject_factor=1e9)  # the recipe keeps every view
    assert abs(result.rms_px - PUBLISHED_RMS) < 0.01
    np.testing.assert_allclose(result.camera.K, PUBLISHED_K, rtol=0.01)


def test_opencv_stereo_chessboard_baseline_in_squares():
    root = shared_data("real", "opencv_stereo_chessboard")
    board = Board("checkerboard", 9, 6, 1.0)  # unit squares: the baseline comes out in squares
    name = lambda p: p.split("/")[-1][-6:-4]  # noqa: E731 - pair left01 with right01
    left = _views(str(root / "left*.jpg"), board, name)
    right = _views(str(root / "right*.jpg"), board, name)
    result = calibrate_stereo(left, right, (640, 480))
    assert abs(result.baseline_m - 3.33) < 0.05
    assert result.lc_T_rc[0, 3] > 3.2  # the right camera is to the right (+x) of the left one


def test_charuco_calibration_on_the_opencv_tutorial_images():
    root = shared_data("real", "opencv_contrib_aruco")
    board = Board("charuco", 5, 7, 0.04, 0.02, "DICT_6X6_250")
    views = _views(str(root / "img_0*.jpg"), board)
    result = calibrate_mono(views, (640, 480))
    published = read_opencv_camera(root / "tutorial_camera_charuco.yml")
    assert result.rms_px < 0.25  # published 0.18235
    np.testing.assert_allclose(result.camera.K[:2, :], published.K[:2, :], rtol=0.02)


def test_reading_opencv_yaml_files():
    root = shared_data("real", "opencv_stereo_chessboard")
    cam = read_camera(root / "left_intrinsics.yml")
    assert (cam.width, cam.height) == (640, 480) and abs(cam.fx - 535.916) < 0.01
    m1 = read_opencv_camera(root / "intrinsics.yml")
    assert abs(m1.fx - 534.8) < 0.1


def test_ros_yaml_round_trip(tmp_path):
    cam = read_camera(shared_data("real", "opencv_stereo_chessboard", "left_intrinsics.yml"))
    path = write_ros_camera(tmp_path / "left.yaml", cam)
    back = read_ros_camera(path)
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.D, cam.D)
    assert back.P.shape == (3, 4) and back.width == 640
    text = path.read_text()
    for key in (
        "image_width",
        "camera_matrix",
        "distortion_model: plumb_bob",
        "rectification_matrix",
        "projection_matrix",
    ):
        assert key in text


def test_bad_inputs(tmp_path):
    with pytest.raises(CalibrationError, match="at least 3 are needed"):
        calibrate_mono([], (640, 480))
    bad = tmp_path / "x.yaml"
    bad.write_text("camera_matrix: {rows: 3, cols: 3, data: [1, 2]}\nimage_width: 10\nimage_height: 10\n")
    from dvstear.camera.model import CameraError

    with pytest.raises(CameraError, match="do not fill 3x3"):
        read_ros_camera(bad)
    with pytest.raises(CalibrationError, match="look like 9x6"):
        Board.parse("nine", 0.01)


def test_the_tutorial_reprojection_metric_is_each_views_rms_over_the_root_of_its_point_count():
    """The paper's Table II figure (OpenCV's tutorial: a view's residual norm over its point count):
    0.216 px RMS on an 8 x 8 board prints as 0.027."""
    from dvstear.calibration.intrinsics import tutorial_reprojection_error

    assert tutorial_reprojection_error([0.216, 0.216], 64) == pytest.approx(0.027)
    assert tutorial_reprojection_error([0.1, 0.3], 16) == pytest.approx(0.05)
    with pytest.raises(ValueError):
        tutorial_reprojection_error([], 64)
