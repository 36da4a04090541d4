"""The marker survey (bundle adjustment of the task's marker map) and the stereo registration,
against a task built off its file by known amounts, seen by a calibrated stereo pair.

Synthetic views (the true corners projected through the true cameras, 0.15 px of noise) so that the
truth is exact and the test is quick; the same estimators on the twin's rendered images are
measured by the twin calibration (``tests/calibration/test_twin_end_to_end.py``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dvstear.calibration.rig import Rig
from dvstear.geometry import transform_error
from dvstear.registration.aruco import Detection, RegistrationError
from dvstear.registration.scene import register_scene, register_stereo
from dvstear.registration.survey import SurveyError, SurveyResult, SurveyView, _kabsch, survey_markers
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.errors import ErrorModel, built_task
from dvstear.tasks.definition import load_task

NOISE_PX = 0.15


def _look_at(eye: np.ndarray, roll: float) -> np.ndarray:
    """lc_T_s of a camera at ``eye`` (task frame) looking at the task's origin."""
    z = -eye / np.linalg.norm(eye)
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    R = np.stack([x, y, z])  # rows: the camera's axes in the task frame
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


@pytest.fixture(scope="module")
def scene():
    task = load_task("wire-chaser")
    model = dataclasses.replace(
        ErrorModel.profile("realistic"), marker_placement_m=0.4e-3, marker_rotation_rad=np.radians(1.0)
    )
    built = built_task(task, model, np.random.default_rng(3))
    stereo = EndoscopeConfig(width=640, height=360).stereo()
    cams = (stereo.left, stereo.right)
    rng = np.random.default_rng(7)

    def view(lc_T_s: np.ndarray, frames: int = 2, drop_left: set[int] | None = None) -> SurveyView:
        eyes = []
        for cam, e_T_l in zip(cams, (np.eye(4), np.linalg.inv(stereo.lc_T_rc)), strict=True):
            T = e_T_l @ lc_T_s
            dets = []
            for _ in range(frames):
                ids, corners = [], []
                for mid, m in built.markers.items():
                    if cam is cams[0] and drop_left and mid in drop_left:
                        continue
                    pc = m.corners_s @ T[:3, :3].T + T[:3, 3]
                    px = cam.project(pc) + rng.normal(0.0, NOISE_PX, (4, 2))
                    if np.all((px > 5) & (px < [cam.width - 5, cam.height - 5])):
                        ids.append(mid)
                        corners.append(px)
                dets.append(Detection(np.array(ids, dtype=np.int64), np.array(corners).reshape(-1, 4, 2)))
            eyes.append(dets)
        return SurveyView(eyes[0], eyes[1], cams)

    poses = []
    for k in range(12):
        theta = np.radians(rng.uniform(10, 35))
        phi = rng.uniform(0, 2 * np.pi)
        eye = 0.16 * np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
        poses.append(_look_at(eye, rng.uniform(-0.4, 0.4) + (np.pi if k % 2 else 0.0)))
    views = [view(T) for T in poses]
    return task, built, stereo, cams, views, view


def _gauge(task, built) -> np.ndarray:
    """The built corners' best rigid fit onto the file's: the frame a survey can know (module docstring)."""
    src = np.concatenate([built.markers[m].corners_s for m in task.marker_ids])
    R, t = _kabsch(src, np.concatenate([task.markers[m].corners_s for m in task.marker_ids]))
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = R, t
    return G


def _corner_error_mm(markers: dict, truth) -> float:
    return float(np.mean([np.linalg.norm(markers[m] - truth.markers[m].corners_s, axis=1).mean() for m in markers]))


def test_the_survey_finds_the_markers_where_they_were_built(scene):
    task, built, stereo, _cams, views, _view = scene
    survey = survey_markers(views, task, stereo.lc_T_rc)
    assert survey.views == 12 and survey.observed == task.marker_ids
    file_err = _corner_error_mm({m: task.markers[m].corners_s for m in task.markers}, built) * 1e3
    got_err = _corner_error_mm(survey.markers, built) * 1e3
    # the truth up to the gauge (the map's pose as a whole, which the images cannot tell): the
    # built corners moved by their best fit onto the file's
    G = _gauge(task, built)
    R, t = G[:3, :3], G[:3, 3]
    gauged = dataclasses.replace(
        built, markers={m: dataclasses.replace(mk, corners_s=mk.corners_s @ R.T + t) for m, mk in built.markers.items()}
    )
    gauge_err = _corner_error_mm(survey.markers, gauged) * 1e3
    # measured: the file 0.46 mm from the built corners, the survey 0.27 mm from them and 0.034 mm
    # up to the gauge: what is left is the build's mean displacement over six markers, which no
    # image shows and which cancels between a recording and its playback on the same task
    assert file_err > 0.3
    assert got_err < 0.8 * file_err, (got_err, file_err)
    assert gauge_err < 0.08, gauge_err
    assert survey.rms_px < 0.3 < survey.rms_px_file  # the corners' noise is 0.15 px
    # fiducials at marker corners moved with them; the survey's task is the file's, surveyed
    surveyed = survey.apply(task)
    assert "surveyed" in surveyed.source and surveyed.raw == task.raw
    name = next(
        n for n, p in task.fiducials.items() if np.linalg.norm(task.markers[0].corners_s - p, axis=1).min() < 1e-9
    )
    assert np.linalg.norm(surveyed.fiducials[name] - built.fiducials[name]) < 0.5 * np.linalg.norm(
        task.fiducials[name] - built.fiducials[name]
    )


def test_registration_against_the_survey_is_better_than_against_the_file(scene):
    task, built, stereo, cams, views, view = scene
    surveyed = survey_markers(views, task, stereo.lc_T_rc).apply(task)
    lc_T_s = _look_at(np.array([0.03, -0.05, 0.14]), 0.2)  # a view the survey did not use
    v = view(lc_T_s, frames=10)
    with_file = register_stereo(v.left, v.right, task, cams, stereo.lc_T_rc)[0].c_T_s
    with_survey = register_stereo(v.left, v.right, surveyed, cams, stereo.lc_T_rc)[0].c_T_s
    # in the surveyed frame (the gauge, see the survey's docstring)
    truth = lc_T_s @ np.linalg.inv(_gauge(task, built))
    f_mm, f_rad = transform_error(with_file, truth)
    s_mm, s_rad = transform_error(with_survey, truth)
    # measured: 0.25 mm / 0.85 deg against the file, 0.084 mm / 0.024 deg against the survey
    assert s_mm < 0.15e-3 and np.degrees(s_rad) < 0.15, (s_mm, np.degrees(s_rad), f_mm, np.degrees(f_rad))
    assert s_mm < f_mm and s_rad < 0.5 * f_rad


def test_stereo_registration_lends_one_eyes_markers_to_the_other(scene):
    _task, built, stereo, cams, _views, view = scene
    lc_T_s = _look_at(np.array([-0.02, 0.04, 0.15]), -0.3)
    # the left eye sees one marker only (the others "out of its view"), the right all of them
    v = view(lc_T_s, frames=10, drop_left={0, 1, 2, 3, 4})
    left_alone = register_scene(v.left, built, cams[0])
    left, right = register_stereo(v.left, v.right, built, cams, stereo.lc_T_rc)
    assert left.stereo and right.stereo and left_alone.marker_ids == [5]
    np.testing.assert_allclose(right.c_T_s, np.linalg.inv(stereo.lc_T_rc) @ left.c_T_s, atol=1e-12)
    a_mm, a_rad = transform_error(left_alone.c_T_s, lc_T_s)
    s_mm, s_rad = transform_error(left.c_T_s, lc_T_s)
    assert s_mm < 0.1e-3 and np.degrees(s_rad) < 0.1  # the task as built: only the corners' noise
    assert s_mm < a_mm and s_rad < a_rad


def test_stereo_registration_with_one_eye_blind_and_with_both(scene):
    _task, built, stereo, cams, _views, view = scene
    lc_T_s = _look_at(np.array([0.0, 0.03, 0.15]), 0.0)
    v = view(lc_T_s, frames=10)
    empty = [Detection(np.zeros(0, dtype=np.int64), np.zeros((0, 4, 2))) for _ in v.left]
    left, _ = register_stereo(empty, v.right, built, cams, stereo.lc_T_rc)
    mm, rad = transform_error(left.c_T_s, lc_T_s)
    assert mm < 0.2e-3 and np.degrees(rad) < 0.2 and left.inliers == 0  # the right eye's corners carry it
    with pytest.raises(RegistrationError, match="only 0 detections"):
        register_stereo(empty, empty, built, cams, stereo.lc_T_rc)


def test_too_few_views_and_a_survey_of_another_task(scene):
    task, _built, stereo, _cams, views, _view = scene
    with pytest.raises(SurveyError, match="only 2 views registered"):
        survey_markers(views[:2], task, stereo.lc_T_rc)
    survey = survey_markers(views[:5], task, stereo.lc_T_rc)
    with pytest.raises(SurveyError, match="not 'pick-and-place'"):
        survey.apply(load_task("pick-and-place"))


def test_the_rig_keeps_the_survey_and_registers_with_it(scene, tmp_path):
    task, _built, stereo, _cams, views, _view = scene
    survey = survey_markers(views[:6], task, stereo.lc_T_rc)
    rig = Rig(tmp_path / "rig")
    assert rig.as_built(task) is task  # no survey yet: the file
    rig.save_survey(survey, "test views")
    back = rig.survey(task.name)
    assert isinstance(back, SurveyResult) and back.observed == survey.observed
    for m in task.markers:
        np.testing.assert_allclose(back.markers[m], survey.markers[m])
    built = rig.as_built(task)
    assert str(rig.path) in built.source
    assert "survey_wire-chaser" in rig.metadata()["calibrations"]
    # a hand-edited survey that is not one says so
    (rig.path / "survey_wire-chaser.yaml").write_text("task: wire-chaser\nmarkers: 3\n")
    with pytest.raises(SurveyError, match="not a marker survey"):
        rig.as_built(task)
