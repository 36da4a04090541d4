"""Estimates no dVRK could produce are refused (exit 2, nothing written), with the likely cause named;
the right input still gives the right answer (issue 30)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from dvstear.cli.calibrate import API_COLUMNS, HAND_EYE_COLUMNS
from dvstear.cli.main import main
from dvstear.geometry.transforms import pq_xyzw_from_transform
from tests.conftest import shared_data


def _camodocal_pairs(path, order: str, n: int = 15) -> None:
    """The first ``n`` real robot/tag pose pairs of the camodocal example (eye-to-hand: the camera
    fixed, the tag on the arm), written as the CLI's CSV, quaternions in ``order``."""
    import cv2

    fs = cv2.FileStorage(
        str(shared_data("real", "handeye_camodocal_example", "TransformPairsInput.yml")), cv2.FILE_STORAGE_READ
    )
    lines = [",".join(HAND_EYE_COLUMNS)]
    for i in range(n):
        row = []
        for T in (fs.getNode(f"T1_{i}").mat(), fs.getNode(f"T2_{i}").mat()):
            t, q = pq_xyzw_from_transform(np.asarray(T, dtype=np.float64))
            row += [*t, *(q if order == "xyzw" else np.r_[q[3], q[:3]])]
        lines.append(",".join(repr(float(v)) for v in row))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.slow
def test_real_hand_eye_pairs_in_wxyz_order_are_refused_and_the_right_order_gives_the_answer(tmp_path, capsys):
    _camodocal_pairs(tmp_path / "wxyz.csv", "wxyz")
    args = ["calibrate", "hand-eye", "--eye-to-hand", "--json"]
    assert main([*args, "--pairs", str(tmp_path / "wxyz.csv")]) == 2
    err = capsys.readouterr().err
    assert "w, x, y, z" in err and "qx, qy, qz, qw" in err
    _camodocal_pairs(tmp_path / "xyzw.csv", "xyzw")
    assert main([*args, "--pairs", str(tmp_path / "xyzw.csv")]) == 0
    doc = json.loads(capsys.readouterr().out)
    # the published eye-to-hand result (SOURCE.txt): the camera about 1.5 m from the arm's base
    assert 1.0 < np.linalg.norm(np.asarray(doc["cart_T_c"])[:3, 3]) < 2.0
    assert doc["residual_mm"]["rms"] < 50.0 and len(doc["inliers"]) >= 8


@pytest.mark.slow
def test_hand_eye_into_a_rig_and_a_camera_far_from_the_scope_refused(tmp_path, capsys, rng):
    from dvstear.calibration.rig import Rig
    from tests.conftest import random_transform, write_hand_eye_pairs

    def pairs(path, X):
        write_hand_eye_pairs(path, rng, X)

    near = random_transform(rng, 0.01)
    pairs(tmp_path / "near.csv", near)
    assert main(["calibrate", "hand-eye", "--pairs", str(tmp_path / "near.csv"), "--rig", str(tmp_path / "rig")]) == 0
    np.testing.assert_allclose(Rig(tmp_path / "rig").ecm_T_c("left"), near, atol=1e-6)
    far = random_transform(rng, 0.01)
    far[:3, 3] = [0.3, 0.0, 0.0]  # 30 cm from the ECM's tip: not a camera at the scope's tip
    pairs(tmp_path / "far.csv", far)
    cmd = ["calibrate", "hand-eye", "--pairs", str(tmp_path / "far.csv"), "--rig", str(tmp_path / "rig2")]
    assert main(cmd) == 2
    assert "from the ECM's tip frame" in capsys.readouterr().err
    assert not (tmp_path / "rig2" / "hand_eye.yaml").exists()  # nothing written
    assert main([*cmd, "--accept-implausible"]) == 0
    assert "implausible" in (tmp_path / "rig2" / "rig.yaml").read_text()


def test_api_correction_into_a_rig_and_an_impossible_one_refused(tmp_path, capsys, rng):
    from scipy.spatial.transform import Rotation

    from dvstear.calibration.rig import Rig

    def random_transform(rng, scale):  # a setup-joint-sized correction: centimetres, degrees
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, 0.05, 3)).as_matrix()
        T[:3, 3] = rng.uniform(-scale, scale, 3)
        return T

    def points(path, T):
        rep = rng.uniform(-0.05, 0.05, (16, 3)) + [0, 0, 0.1]
        act = rep @ T[:3, :3].T + T[:3, 3]
        lines = [",".join([*API_COLUMNS, "set"])]
        for i, (r, a) in enumerate(zip(rep, act, strict=True)):
            lines.append(",".join([*(repr(float(v)) for v in [*r, *a]), "fit" if i < 8 else "test"]))
        path.write_text("\n".join(lines) + "\n")

    small = random_transform(rng, 0.01)
    points(tmp_path / "p.csv", small)
    args = ["calibrate", "api", "--points", str(tmp_path / "p.csv"), "--rig", str(tmp_path / "rig"), "--psm", "PSM1"]
    assert main(args) == 0
    np.testing.assert_allclose(Rig(tmp_path / "rig").c_T_ck("PSM1", "left"), small, atol=1e-9)
    huge = random_transform(rng, 0.01)
    huge[:3, 3] = [0.5, 0.0, 0.0]  # half a metre: no setup joint is that wrong
    points(tmp_path / "q.csv", huge)
    assert main(["calibrate", "api", "--points", str(tmp_path / "q.csv")]) == 2
    assert "API correction" in capsys.readouterr().err


def test_a_stereo_baseline_no_dvrk_has_is_refused_naming_the_square_size(tmp_path, capsys):
    """`sim calibration-images` renders 3 mm squares; calibrated as 25 mm squares (the README's
    example value) the baseline comes out 8x too long: refused, the square size named."""
    views = tmp_path / "views"
    assert main(["sim", "calibration-images", "--out", str(views), "--views", "10", "--resolution", "640x360"]) == 0
    args = ["calibrate", "stereo", "--left", str(views / "left_*.png"), "--right", str(views / "right_*.png")]
    args += ["--board", "9x6", "--rig", str(tmp_path / "rig")]
    assert main([*args, "--square", "0.025"]) == 2
    err = capsys.readouterr().err
    assert "stereo baseline" in err and "--square" in err
    assert not (tmp_path / "rig" / "stereo.yaml").exists() and not (tmp_path / "rig" / "left.yaml").exists()
    assert main([*args, "--square", "0.003"]) == 0
    data = yaml.safe_load((tmp_path / "rig" / "rig.yaml").read_text())
    assert "implausible" not in json.dumps(data)
