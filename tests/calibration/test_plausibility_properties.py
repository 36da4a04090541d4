"""Property tests (hypothesis) of the verdicts: an estimate a dVRK gives passes; the same estimate
through a misreading (a board's square in another unit, millimetres, clocks of two computers, video
of another resolution) is refused, or corrected and said, with its cause named; never passed silently."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dvstear.calibration import plausibility
from dvstear.camera import CameraModel
from dvstear.camera.model import CameraError, for_video


@settings(max_examples=40, deadline=None)
@given(
    baseline_mm=st.floats(3.0, 8.0),
    square_mm=st.floats(2.0, 30.0),
    factor=st.sampled_from([1.0, 25.0 / 3.0, 1000.0, 1e-3, 10.0, 0.1]),
)
def test_a_stereo_baseline_read_with_a_wrong_square_is_refused_naming_the_square(baseline_mm, square_mm, factor):
    # a board calibrated with --square s * factor: everything metric scales by factor
    T = np.eye(4)
    T[0, 3] = baseline_mm * 1e-3 * factor
    v = plausibility.stereo(T, square_m=square_mm * 1e-3 * factor)
    if factor == 1.0:
        assert v.ok, v.message()
    else:
        assert not v.ok and "--square" in v.message()


@settings(max_examples=40, deadline=None)
@given(baseline_mm=st.floats(3.0, 8.0))
def test_left_and_right_swapped_is_refused(baseline_mm):
    T = np.eye(4)
    T[0, 3] = -baseline_mm * 1e-3
    v = plausibility.stereo(T)
    assert not v.ok and "swapped" in v.message()


@settings(max_examples=40, deadline=None)
@given(latency_ms=st.floats(0.0, 400.0), skew_s=st.sampled_from([0.0, 1.0, -1.0, 3600.0, 0.6]))
def test_a_latency_with_two_computers_clocks_apart_is_refused(latency_ms, skew_s):
    v = plausibility.latency(round((latency_ms + skew_s * 1e3) * 1e6))
    assert v.ok is (skew_s == 0.0)
    if not v.ok:
        assert "clocks disagree" in v.message()


@settings(max_examples=40, deadline=None)
@given(
    size=st.sampled_from([(1920, 1080), (1280, 720), (960, 540), (640, 480), (1280, 1024)]),
    scale=st.sampled_from([1.0, 0.5, 2.0 / 3.0, 1.5]),
    other_aspect=st.booleans(),
)
def test_a_calibration_for_another_resolution_is_scaled_or_refused(size, scale, other_aspect):
    w, h = size
    K = np.array([[0.8 * w, 0, (w - 1) / 2], [0, 0.8 * w, (h - 1) / 2], [0, 0, 1]])
    pair = (CameraModel(w, h, K, np.zeros(5), name="left"), CameraModel(w, h, K, np.zeros(5), name="right"))
    video = (round(w * scale), round(h * scale * (0.75 if other_aspect else 1.0)))
    if other_aspect:
        with pytest.raises(CameraError, match="another aspect ratio"):
            for_video(pair, video)
        return
    left, _ = for_video(pair, video)
    assert left.size == video
    # the same field of view: a point projects to the same place, scaled
    p = np.array([[0.01, -0.005, 0.1]])
    np.testing.assert_allclose(
        (left.project(p)[0] + 0.5) / np.array(video), (pair[0].project(p)[0] + 0.5) / np.array(size), atol=2e-3
    )


@settings(max_examples=40, deadline=None)
@given(depth_m=st.floats(0.03, 0.2), factor=st.sampled_from([1.0, 10.0, 100.0, 1000.0]))
def test_a_registration_of_a_task_in_other_units_is_refused(depth_m, factor):
    """A task's markers read ``factor`` times too large put the task ``factor`` times farther: refused
    whenever that is beyond the endoscope's working range (a tenfold error at under 4 cm is not: it
    looks like a task 30 cm away; millimetres for metres, 1000x, the task file's own check refuses)."""
    T = np.eye(4)
    T[2, 3] = depth_m * factor
    centres = np.array([[0.0, 0.0, 0.0], [0.02, 0.01, 0.0]]) * factor
    v = plausibility.registration(T, centres)
    distance = float(np.median(np.linalg.norm(centres + T[:3, 3], axis=1)))  # the markers', from the camera
    if distance <= plausibility.LIMITS["registration_distance_m"][1]:
        assert v.ok, v.message()
    else:
        assert not v.ok and "marker size in other units" in v.message()
    if factor >= 100.0:
        assert not v.ok
