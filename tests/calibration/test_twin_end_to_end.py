"""The whole calibration on the twin, from rendered images and reported kinematics (paper Tables II-IV)."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.slow
@pytest.mark.xdist_group("twin-calibration-A")  # one worker computes the calibration for both
def test_calibration_end_to_end_on_the_twin(twin_calibration_a, capsys):
    report, rig = twin_calibration_a
    with capsys.disabled():
        print("\n" + report.tables())
    # Table II: sub-pixel intrinsics, focal length within 0.5 % of the truth
    for eye in ("left", "right"):
        assert getattr(report.stereo, eye).rms_px < 0.15
        assert report.intrinsics_vs_truth[eye]["fx_pct"] < 0.5
    # Table III: 31 poses fitted, 10 held out
    for eye in ("left", "right"):
        mm, deg = report.hand_eye_heldout[eye]
        assert len(mm) == 10 and mm.mean() < 1.5 and deg.mean() < 0.5
        assert report.hand_eye_vs_truth[eye][0] < 1.0 and report.hand_eye_vs_truth[eye][1] < 1.0
    # Table IV: 8 points fitted, 8 held out; well under the paper's 0.55 mm
    held = np.concatenate([r.heldout_residual_mm for r in report.api.values()])
    assert held.size == 4 * 8
    assert held.mean() < 0.5
    assert all(r.uncorrected_heldout_mm.mean() > 5.0 for r in report.api.values())
    # everything is in the rig folder, with its errors
    meta = rig.metadata()["calibrations"]
    for key in (
        "intrinsics_left",
        "intrinsics_right",
        "stereo",
        "hand_eye_left",
        "hand_eye_right",
        "api_correction_PSM1_left",
        "api_correction_PSM3_right",
    ):
        assert key in meta and "errors" in meta[key] and "when" in meta[key]
    np.testing.assert_allclose(rig.ecm_T_c("left"), report.hand_eye["left"].hand_T_cam)
    assert rig.camera("right").width == 960
