"""Camera model: projection agrees with OpenCV, scaling keeps the lens, bad intrinsics are refused."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dvstear.camera import CameraModel
from dvstear.camera.model import CameraError


def test_project_and_undistort_round_trip(rng):
    cam = CameraModel(1920, 1080, [[1450, 0, 960], [0, 1452, 540], [0, 0, 1]], [-0.3, 0.11, 0.0004, -0.0003, 0])
    p = np.c_[rng.uniform(-0.04, 0.04, (200, 2)), rng.uniform(0.08, 0.15, 200)]
    uv = cam.project(p)
    ref, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, cam.D)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-9)
    xy = cam.undistort_pixels(uv)
    np.testing.assert_allclose(xy, p[:, :2] / p[:, 2:], atol=1e-6)
    assert np.isnan(cam.project([[0, 0, -1.0]])).all()


def test_scaled_keeps_the_field_of_view():
    cam = CameraModel(1920, 1080, [[1450, 0, 959.5], [0, 1450, 539.5], [0, 0, 1]], np.zeros(5))
    small = cam.scaled(960, 540)
    p = np.array([[0.01, -0.02, 0.1]])
    uv_big, uv_small = cam.project(p)[0], small.project(p)[0]
    np.testing.assert_allclose((uv_small + 0.5) * 2.0 - 0.5, uv_big, atol=1e-9)


def test_bad_intrinsics():
    with pytest.raises(CameraError, match="fx, fy > 0"):
        CameraModel(640, 480, [[-1, 0, 320], [0, 1, 240], [0, 0, 1]], np.zeros(5))
    with pytest.raises(CameraError, match="distortion coefficients"):
        CameraModel(640, 480, np.eye(3), np.zeros(3))
    with pytest.raises(CameraError, match="NaN"):
        CameraModel(640, 480, [[500, 0, 320], [0, 500, np.nan], [0, 0, 1]], np.zeros(5))


def test_a_calibration_for_another_resolution_is_scaled_and_said_or_refused(caplog, monkeypatch):
    """Video at half the calibration's resolution: scaled (the same field of view), said once; video of
    another aspect ratio (a cropping mode, another camera): refused, with both sizes named."""
    import dvstear.camera.model as model
    from dvstear.camera.model import for_video

    monkeypatch.setattr(model, "_said", set())  # said once per process: not yet in this test's

    K = np.array([[1000.0, 0, 639.5], [0, 1000.0, 359.5], [0, 0, 1]])
    pair = (CameraModel(1280, 720, K, np.zeros(5), name="left"), CameraModel(1280, 720, K, np.zeros(5), name="right"))
    assert for_video(pair, (1280, 720)) is pair
    with caplog.at_level("WARNING"):
        half = for_video(pair, (640, 360))
    assert half[0].size == (640, 360) and half[0].K[0, 0] == pytest.approx(500.0)
    assert "for 1280x720 images, the video is 640x360: intrinsics scaled" in caplog.text
    with pytest.raises(CameraError, match=r"for 1280x720 images, the video is 640x480 \(another aspect ratio"):
        for_video(pair, (640, 480))
