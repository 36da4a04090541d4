"""The verdicts of what no dVRK gives, beyond the cameras and the hand-eye (tests/cli/test_plausibility.py):
the temporal calibration and the marker survey, refused on their way into the rig (nothing written)
or written marked when accepted."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dvstear.calibration import plausibility
from dvstear.calibration.plausibility import ImplausibleError
from dvstear.calibration.rig import Rig
from dvstear.registration.survey import SurveyResult


@pytest.mark.parametrize(
    ("ms", "ok"), [(0.0, True), (62.0, True), (147.0, True), (480.0, True), (-150.0, False), (900.0, False)]
)
def test_latency_within_a_video_pipeline(ms, ok):
    v = plausibility.latency(round(ms * 1e6))
    assert v.ok is ok
    if not ok:
        assert "clocks disagree" in v.message()


def test_latency_at_the_edge_of_the_search_is_no_estimate():
    v = plausibility.latency(400_000_000, (-100.0, 400.0))
    assert not v.ok and "edge of the search" in v.message()
    assert plausibility.latency(120_000_000, (-100.0, 400.0)).ok


def test_rig_refuses_an_impossible_latency_and_keeps_the_old_one(tmp_path):
    rig = Rig(tmp_path / "rig")
    rig.save_video_latency(80_000_000, "first", {})
    with pytest.raises(ImplausibleError, match="video latency of -300 ms") as exc:
        rig.save_video_latency(-300_000_000, "clocks off", {})
    assert exc.value.exit_code == 2
    assert rig.video_latency_ns() == 80_000_000
    rig.save_video_latency(-300_000_000, "clocks off", {}, accept_implausible=True)
    assert rig.video_latency_ns() == -300_000_000
    assert rig.accepted_implausible() == ("video_latency",)


def _survey(moved_mm: float = 0.4, scale: float = 1.002, rms_px: float = 0.5) -> SurveyResult:
    corners = np.array([[0, 0, 0], [0.01, 0, 0], [0.01, 0.01, 0], [0, 0.01, 0]], dtype=np.float64)
    return SurveyResult(
        task_name="wire-chaser",
        markers={0: corners, 1: corners + 0.03},
        fiducials={},
        observed=[0, 1],
        views=12,
        rms_px=rms_px,
        rms_px_file=1.5,
        scale=scale,
        moved_mm={0: moved_mm, 1: 0.2},
    )


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"moved_mm": 25.0}, "marker 0 25.0 mm from where the task file"),
        ({"scale": 1.12}, "print scale of 1.120"),
        ({"rms_px": 9.0}, "reprojection error of 9.0 px"),
    ],
)
def test_rig_refuses_a_survey_no_build_gives(tmp_path, change, message):
    rig = Rig(tmp_path / "rig")
    good = _survey()
    assert plausibility.survey(good.moved_mm, good.scale, good.rms_px).ok
    rig.save_survey(good, "first")
    bad = _survey(**change)
    with pytest.raises(ImplausibleError, match=message):
        rig.save_survey(bad, "second")
    assert rig.survey("wire-chaser").scale == pytest.approx(good.scale)  # the old survey kept
    rig.save_survey(bad, "second", accept_implausible=True)
    assert "survey_wire-chaser" in rig.accepted_implausible()
    assert dataclasses.asdict(rig.survey("wire-chaser"))["scale"] == pytest.approx(bad.scale)


def test_an_api_correction_that_misses_its_held_out_touches_by_centimetres_is_refused():
    T = np.eye(4)
    T[:3, 3] = [0.004, -0.002, 0.003]
    assert plausibility.rigid_correction(T, [0.8, 1.1], [1.5, 2.0]).ok
    v = plausibility.rigid_correction(T, [0.8, 1.1], [31.0, 40.0])
    assert not v.ok and "held-out touches 36 mm off" in v.message()
