"""Scene registration (Algorithm 1) on the twin's rendered frames, against the true camera pose.

The algorithm is measured on a task built exactly as its file says (the ``rigid`` profile); the
registration of a task built with a lab's tolerances (markers glued 0.3 mm and 0.5 deg off, a
printer's scale) is measured separately, against the same truth."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.geometry import transform_error
from dvstear.registration.aruco import Detection, MarkerDetector, RegistrationError
from dvstear.registration.scene import register_scene
from dvstear.sim import DVRKTwin, SimVideoSource
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.errors import ErrorModel


def _frames(errors: str, robot_seed: int = 0):
    twin = DVRKTwin(
        task="pick-and-place",
        setup="C",
        endoscope=EndoscopeConfig(width=960, height=540),
        error_model=ErrorModel.profile(errors),
        robot_seed=robot_seed,
    )
    video = SimVideoSource(twin)
    detector = MarkerDetector(twin.task.aruco_dictionary)
    dets = []
    for i in range(10):
        f = video.frame_at(twin.epoch_ns + i * 33_333_333, i)
        dets.append((detector.detect(f.left), detector.detect(f.right)))
    video.stop()
    return twin, dets, video.cameras


@pytest.fixture(scope="module")
def frames():
    return _frames("rigid")


def test_a_task_built_with_a_labs_tolerances_registers_within_a_millimetre():
    """Markers off their file positions by the realistic profile's build tolerances: the registration
    is off by what they add (measured 0.36 to 0.98 mm, 0.4 to 1.0 deg over robot seeds 0-2), not more."""
    twin, dets, (left, _) = _frames("realistic", robot_seed=1)
    moved = [
        np.abs(twin.physical_task.markers[m].corners_s - twin.task.markers[m].corners_s).max()
        for m in twin.task.markers
    ]
    assert max(moved) > 2e-4  # the build really is off
    result = register_scene([d[0] for d in dets], twin.task, left)
    dist, ang = transform_error(result.c_T_s, twin.evaluation().lc_T_s(twin.epoch_ns))
    assert dist < 1.5e-3 and np.degrees(ang) < 1.5
    assert result.rms_px < 2.5


def test_register_both_cameras_accurately(frames):
    twin, dets, (left, right) = frames
    truth = twin.evaluation()
    for eye, cam, expected in ((0, left, truth.lc_T_s(twin.epoch_ns)), (1, right, truth.rc_T_s(twin.epoch_ns))):
        result = register_scene([d[eye] for d in dets], twin.task, cam)
        dist, ang = transform_error(result.c_T_s, expected)
        assert dist < 0.2e-3 and np.degrees(ang) < 0.2  # the true intrinsics: sub-0.2 mm
        assert result.frames == 10 and result.n_detect >= 10 and result.rms_px < 0.6


def _only(det: Detection, ids: set[int]) -> Detection:
    keep = np.array([i in ids for i in det.ids])
    return Detection(det.ids[keep], det.corners[keep])


def test_one_marker_visible(frames):
    twin, dets, (left, _) = frames
    truth = twin.evaluation()
    mid = int(dets[0][0].ids[0])
    result = register_scene([_only(d[0], {mid}) for d in dets], twin.task, left)
    dist, ang = transform_error(result.c_T_s, truth.lc_T_s(twin.epoch_ns))
    assert result.marker_ids == [mid]
    assert dist < 2e-3 and np.degrees(ang) < 2.0
    assert result.ambiguity_ratio is not None and result.ambiguity_ratio > 1.5


def test_thin_evidence_fails_clearly(frames):
    twin, dets, (left, _) = frames
    with pytest.raises(RegistrationError, match="only 3 detections"):
        register_scene([_only(d[0], {int(dets[0][0].ids[0])}) for d in dets[:3]], twin.task, left)
    empty = Detection(np.zeros(0, dtype=np.int64), np.zeros((0, 4, 2)))
    with pytest.raises(RegistrationError, match="0 detections"):
        register_scene([empty] * 10, twin.task, left)


def test_moved_between_frames_is_refused(frames):
    twin, dets, (left, _) = frames
    moved = [d[0] for d in dets]
    moved[5] = Detection(moved[5].ids, moved[5].corners + 6.0)  # the camera jumped in frame 5
    with pytest.raises(RegistrationError, match=r"frames disagree|reprojection error"):
        register_scene(moved, twin.task, left, threshold_px=8.0)


def test_a_task_in_other_units_is_refused_not_registered(frames):
    """The task's coordinates read ten times too large (centimetres for millimetres in a task file
    whose magnitudes still pass its unit check): PnP fits the corners perfectly with the task 10x
    farther than any endoscope sees. Every registration of a session (``register_view``, under
    ``register_now``) refuses it as implausible, with the marker size named."""
    import dataclasses

    from dvstear.calibration.collect import register_view
    from dvstear.calibration.plausibility import ImplausibleError
    from dvstear.registration.survey import SurveyView
    from dvstear.tasks.definition import Marker

    twin, dets, cams = frames
    scaled = dataclasses.replace(
        twin.task, markers={m: Marker(mk.id, mk.corners_s * 10.0) for m, mk in twin.task.markers.items()}
    )
    view = SurveyView([d[0] for d in dets], [d[1] for d in dets], cams)
    good, _ = register_view(view, twin.task)
    assert 0.02 < np.linalg.norm(good.c_T_s[:3, 3]) < 0.4
    assert np.linalg.norm(register_scene(view.left, scaled, cams[0]).c_T_s[:3, 3]) > 1.0  # it fits, 10x away
    with pytest.raises(ImplausibleError, match=r"from the camera.*marker size in other units"):
        register_view(view, scaled)
