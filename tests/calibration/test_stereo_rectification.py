"""Stereo files ROS can use: ``left.yaml``/``right.yaml`` carry the rectification ``R`` and ``P``.

Read back with ROS's own parser (Debian's ``python3-camera-calibration-parsers``, run by Debian's
Python, where ROS 1's messages live): the rectified baseline from the right eye's ``P``
(``Tx = -fx' * B``) must match ``stereo.yaml`` within 1 %.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROS_PYTHON = "/usr/bin/python3"

_PARSE = """
import json, sys
import camera_calibration_parsers as ccp
out = {}
for eye in ("left", "right"):
    name, info = ccp.readCalibration(sys.argv[1] + "/" + eye + ".yaml")
    out[eye] = {"name": name, "K": list(info.K), "R": list(info.R), "P": list(info.P), "D": list(info.D),
                "width": info.width, "height": info.height, "model": info.distortion_model}
print(json.dumps(out))
"""


def _ros_parse(rig: Path) -> dict:
    if not Path(ROS_PYTHON).exists():
        pytest.skip(f"{ROS_PYTHON} absent")
    probe = subprocess.run([ROS_PYTHON, "-c", "import camera_calibration_parsers"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip("ROS's camera_calibration_parsers absent (make setup installs python3-camera-calibration-parsers)")
    done = subprocess.run([ROS_PYTHON, "-c", _PARSE, str(rig)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _check_rectified(rig_path: Path) -> None:
    from dvstear.calibration.rig import Rig

    rig = Rig(rig_path)
    doc = _ros_parse(rig_path)
    lc_T_rc = rig.lc_T_rc()
    baseline = float(np.linalg.norm(lc_T_rc[:3, 3]))
    P_l = np.array(doc["left"]["P"]).reshape(3, 4)
    P_r = np.array(doc["right"]["P"]).reshape(3, 4)
    R_l = np.array(doc["left"]["R"]).reshape(3, 3)
    R_r = np.array(doc["right"]["R"]).reshape(3, 3)
    assert P_l[0, 3] == 0.0 and P_l[1, 3] == 0.0
    assert P_r[0, 3] < 0 and abs(P_r[1, 3]) < 1e-9  # horizontal rig: Tx = -fx' B, Ty = 0
    rectified_baseline = -P_r[0, 3] / P_r[0, 0]
    assert rectified_baseline == pytest.approx(baseline, rel=0.01), (rectified_baseline, baseline)
    for R in (R_l, R_r):
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
    # the rectified frames share their orientation: R_r R_l^T is the rotation between the eyes
    rc_T_lc = np.linalg.inv(lc_T_rc)
    np.testing.assert_allclose(R_r @ rc_T_lc[:3, :3] @ R_l.T, np.eye(3), atol=1e-9)
    # and the parser reads the same intrinsics dvstear wrote
    for eye in ("left", "right"):
        cam = rig.camera(eye)
        np.testing.assert_allclose(np.array(doc[eye]["K"]).reshape(3, 3), cam.K, rtol=1e-9)
        assert (doc[eye]["width"], doc[eye]["height"]) == cam.size
        assert doc[eye]["name"] == eye


def test_twin_truth_rig_is_rectified_for_ros(tmp_path):
    from dvstear.sim import DVRKTwin
    from dvstear.sim.endoscope import EndoscopeConfig
    from dvstear.sim.oracle import write_truth_rig

    write_truth_rig(DVRKTwin(endoscope=EndoscopeConfig(width=640, height=360)), tmp_path / "rig")
    _check_rectified(tmp_path / "rig")


@pytest.mark.slow
def test_calibrate_stereo_rig_is_rectified_for_ros(tmp_path):
    """`dvstear calibrate stereo --rig` on the twin's rendered board views."""
    from dvstear.cli.main import main

    views = tmp_path / "views"
    assert main(["sim", "calibration-images", "--out", str(views), "--views", "12", "--resolution", "960x540"]) == 0
    args = ["calibrate", "stereo", "--left", str(views / "left_*.png"), "--right", str(views / "right_*.png")]
    assert main([*args, "--board", "9x6", "--square", "0.003", "--rig", str(tmp_path / "rig")]) == 0
    _check_rectified(tmp_path / "rig")
    truth = json.loads((views / "truth.json").read_text())
    from dvstear.calibration.rig import Rig

    true_baseline = np.linalg.norm(np.array(truth["lc_T_rc"])[:3, 3])
    assert np.linalg.norm(Rig(tmp_path / "rig").lc_T_rc()[:3, 3]) == pytest.approx(true_baseline, rel=0.02)


def test_rectification_survives_a_resolution_change(tmp_path):
    from dvstear.calibration.rig import Rig
    from dvstear.sim import DVRKTwin
    from dvstear.sim.endoscope import EndoscopeConfig
    from dvstear.sim.oracle import write_truth_rig

    write_truth_rig(DVRKTwin(endoscope=EndoscopeConfig(width=640, height=360)), tmp_path / "rig")
    right = Rig(tmp_path / "rig").camera("right")
    half = right.scaled(320, 180)
    assert -half.P[0, 3] / half.P[0, 0] == pytest.approx(-right.P[0, 3] / right.P[0, 0], rel=1e-12)
