"""The twin's endoscope images: OpenCV's ArucoDetector finds every marker of the task, with
corners within 1 px of where the true camera model projects them (unoccluded corners)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dvstear.sim import DVRKTwin
from dvstear.sim.sources import SimVideoSource

CORNER_TOL_PX = 1.0


def _detector(twin: DVRKTwin) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(twin.task.aruco_dictionary_object(), params)


def _check(task: str, setup: str, fractions=(0.0, 0.5, 0.95)) -> dict:
    twin = DVRKTwin(task=task, setup=setup)
    video = SimVideoSource(twin)
    truth = twin.evaluation()
    detector = _detector(twin)
    found: set[int] = set()
    errors = []
    renderer = video._render()
    for frac in fractions:
        stamp = twin.epoch_ns + int(frac * twin.duration_ns)
        frame = video.frame_at(stamp)
        # no claim on a corner within 10 px of an occluder: the detector's sub-pixel window (11 x 11
        # px) and its edge fit see what is beside the marker (a shaft 10 px away moved one by 4 px)
        masks = renderer.occluder_masks(stamp, dilate_px=10)
        for img, cam, eye_T_s, mask in (
            (frame.left, frame.left_camera, truth.lc_T_s(stamp), masks[0]),
            (frame.right, frame.right_camera, truth.rc_T_s(stamp), masks[1]),
        ):
            corners, ids, _ = detector.detectMarkers(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY))
            assert ids is not None, f"{task} {setup}: no marker found at t={frac}"
            for c, mid in zip(corners, ids.ravel(), strict=True):
                assert int(mid) in twin.task.markers, f"detected id {mid} is not in the task"
                expected = cam.project_from(eye_T_s, twin.physical_task.markers[int(mid)].corners_s)  # as built
                for got, exp in zip(c.reshape(4, 2), expected, strict=True):
                    u, v = round(exp[0]), round(exp[1])
                    if 0 <= v < mask.shape[0] and 0 <= u < mask.shape[1] and mask[v, u]:
                        continue  # under an instrument: no claim on this corner
                    errors.append(float(np.linalg.norm(got - exp)))
                found.add(int(mid))
    video.stop()
    return {"found": found, "errors": np.array(errors), "ids": set(twin.task.markers)}


@pytest.mark.slow
def test_every_marker_found_within_a_pixel_setup_a():
    result = _check("wire-chaser", "A")
    assert result["found"] == result["ids"]
    assert result["errors"].max() < CORNER_TOL_PX, result["errors"].max()
    assert np.median(result["errors"]) < 0.4


@pytest.mark.slow
@pytest.mark.parametrize("task", ["wire-chaser", "pick-and-place"])
@pytest.mark.parametrize("setup", ["A", "B", "C"])
def test_every_marker_found_within_a_pixel_each_setup(task, setup):
    result = _check(task, setup)
    assert result["found"] == result["ids"], f"missing markers {result['ids'] - result['found']}"
    assert result["errors"].max() < CORNER_TOL_PX, f"worst corner {result['errors'].max():.2f} px"
    err = result["errors"]
    print(f"{task} {setup}: {len(err)} corners, mean {err.mean():.3f} px, max {err.max():.3f} px")


@pytest.mark.slow
def test_same_seed_same_frames_other_seed_other_noise():
    frames = []
    for seed in (3, 3, 4):
        twin = DVRKTwin(task="pick-and-place", setup="C", seed=seed)
        from dvstear.sim.endoscope import EndoscopeConfig

        twin.endoscope = EndoscopeConfig(width=640, height=360)
        video = SimVideoSource(twin)
        frames.append(video.frame_at(twin.epoch_ns + 5_000_000_000, index=2))
        video.stop()
    assert np.array_equal(frames[0].left, frames[1].left) and np.array_equal(frames[0].right, frames[1].right)
    assert not np.array_equal(frames[0].left, frames[2].left)


def test_lower_resolution_scales_the_camera():
    from dvstear.sim.endoscope import EndoscopeConfig

    twin = DVRKTwin(task="wire-chaser", setup="B", endoscope=EndoscopeConfig(width=960, height=540))
    video = SimVideoSource(twin)
    frame = video.frame_at(twin.epoch_ns)
    video.stop()
    assert frame.left.shape == (540, 960, 3) and frame.left.dtype == np.uint8
    # 726 px: half of 1452 at 1920x1080, times this session's focus (within 0.5 % x 3 of it)
    assert (
        frame.left_camera.width == 960 and abs(frame.left_camera.fx - 726.0 * (1 + twin.endoscope.focus_scale)) < 0.01
    )
    assert abs(twin.endoscope.focus_scale) < 0.015
    # the image is not blank: the task and the drape are there
    assert frame.left.std() > 20


def test_calibration_board_view():
    from dvstear.sim.endoscope import EndoscopeConfig
    from dvstear.sim.render import EndoscopeRenderer, checkerboard_texture

    twin = DVRKTwin(task="wire-chaser", setup="A", endoscope=EndoscopeConfig(width=960, height=540))
    renderer = EndoscopeRenderer(twin)
    cols, rows, square = 9, 6, 0.004
    texture = checkerboard_texture(cols, rows, square_px=40)
    size = ((cols + 3) * square, (rows + 3) * square)
    lc_T_board = np.eye(4)
    lc_T_board[:3, :3] = cv2.Rodrigues(np.array([0.3, -0.2, 0.05]))[0]
    lc_T_board[:3, 3] = [0.002, -0.001, 0.09]
    left, right = renderer.render_target(lc_T_board, texture, size)
    renderer.release()
    for img in (left, right):
        ok, corners = cv2.findChessboardCorners(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), (cols, rows))
        assert ok and corners.shape[0] == cols * rows
    # corners land where the left camera projects them
    gray = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    ok, corners = cv2.findChessboardCorners(gray, (cols, rows))
    corners = cv2.cornerSubPix(
        gray, corners, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
    )
    xs = (np.arange(cols) - (cols - 1) / 2) * square
    ys = -(np.arange(rows) - (rows - 1) / 2) * square
    grid = np.array([[x, y, 0.0] for y in ys for x in xs])
    expected = twin.endoscope.stereo().left.project_from(lc_T_board, grid)
    d = np.linalg.norm(corners.reshape(-1, 2)[:, None, :] - expected[None, :, :], axis=2).min(axis=1)
    assert d.max() < 1.0
