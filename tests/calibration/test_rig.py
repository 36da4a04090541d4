"""The rig folder: round trips, metadata, and clear errors for what is missing."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.calibration.rig import Rig, RigError
from dvstear.camera import CameraModel
from tests.conftest import random_transform


def test_round_trip(tmp_path, rng):
    rig = Rig(tmp_path / "rig")
    cam = CameraModel(1920, 1080, [[1450, 0, 960], [0, 1450, 540], [0, 0, 1]], [-0.3, 0.1, 0, 0, 0])
    rig.save_camera("left", cam, "20 views", {"rms_px": 0.05})
    X = random_transform(rng, 0.01)
    rig.save_hand_eye("left", X, "31 poses", {"heldout_mm": 0.4})
    T = random_transform(rng, 0.02)
    rig.save_api_correction("PSM1", "left", T, "16 touches", {"heldout_mm": 0.3})
    again = Rig(tmp_path / "rig")
    np.testing.assert_allclose(again.camera("left").K, cam.K)
    np.testing.assert_allclose(again.ecm_T_c("left"), X, atol=1e-12)
    np.testing.assert_allclose(again.T_cor("PSM1", "left"), T, atol=1e-12)
    meta = again.metadata()["calibrations"]
    assert meta["hand_eye_left"]["source"] == "31 poses" and meta["intrinsics_left"]["errors"]["rms_px"] == 0.05
    assert (tmp_path / "rig" / "left.yaml").read_text().startswith("image_width")


def test_missing_calibrations_say_what_to_run(tmp_path):
    rig = Rig(tmp_path / "empty")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RigError, match="dvstear calibrate camera"):
        rig.camera("left")
    with pytest.raises(RigError, match="no hand-eye"):
        rig.ecm_T_c("right")
    with pytest.raises(RigError, match="no API correction"):
        rig.T_cor("PSM3", "left")
