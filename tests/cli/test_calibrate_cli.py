"""`dvstear calibrate ...` and `dvstear register` on files, with --json output."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dvstear.cli.main import main
from dvstear.geometry import invert, pq_xyzw_from_transform, transform_error
from tests.conftest import random_transform, shared_data


def _json(capsys):
    return json.loads(capsys.readouterr().out)


def test_calibrate_camera_json(capsys, tmp_path):
    root = shared_data("real", "opencv_stereo_chessboard")
    rc = main(
        [
            "calibrate",
            "camera",
            "--images",
            str(root / "left*.jpg"),
            "--board",
            "9x6",
            "--square",
            "0.025",
            "--json",
            "--rig",
            str(tmp_path / "rig"),
        ]
    )
    assert rc == 0
    doc = _json(capsys)
    assert {"rms_px", "K", "dist"} <= set(doc) and abs(doc["rms_px"] - 0.1963) < 0.01
    assert (tmp_path / "rig" / "left.yaml").is_file()


def _pairs_csv(path, hand, cam):
    from dvstear.cli.calibrate import HAND_EYE_COLUMNS

    header = ",".join(HAND_EYE_COLUMNS)
    lines = [header]
    for h, c in zip(hand, cam, strict=True):
        th, qh = pq_xyzw_from_transform(h)
        tc, qc = pq_xyzw_from_transform(c)
        lines.append(",".join(repr(float(v)) for v in [*th, *qh, *tc, *qc]))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.slow
def test_calibrate_hand_eye_csv(capsys, tmp_path, rng):
    X = random_transform(rng, 0.01)
    Y = random_transform(rng, 0.3)
    hand = [random_transform(rng, 0.2) for _ in range(12)]
    cam = [invert(X) @ invert(h) @ Y for h in hand]
    _pairs_csv(tmp_path / "pairs.csv", hand, cam)
    assert main(["calibrate", "hand-eye", "--pairs", str(tmp_path / "pairs.csv"), "--json"]) == 0
    doc = _json(capsys)
    dist, ang = transform_error(np.array(doc["ecm_T_c"]), X)
    assert dist < 1e-9 and ang < 1e-9 and doc["inliers"] == list(range(12))
    # eye-to-hand: camera fixed in the base, target on the hand
    base_T_cam = random_transform(rng, 0.5)
    hand_T_target = random_transform(rng, 0.05)
    cam2 = [invert(base_T_cam) @ h @ hand_T_target for h in hand]
    _pairs_csv(tmp_path / "e2h.csv", hand, cam2)
    assert main(["calibrate", "hand-eye", "--pairs", str(tmp_path / "e2h.csv"), "--eye-to-hand", "--json"]) == 0
    dist, _ = transform_error(np.array(_json(capsys)["cart_T_c"]), base_T_cam)
    assert dist < 1e-9


def test_calibrate_api_csv(capsys, tmp_path, rng):
    from scipy.spatial.transform import Rotation

    T = np.eye(4)  # a correction a dVRK's setup joints could need: centimetres, degrees
    T[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, 0.05, 3)).as_matrix()
    T[:3, 3] = rng.uniform(-0.03, 0.03, 3)
    rep = rng.uniform(-0.04, 0.04, (16, 3))
    act = rep @ T[:3, :3].T + T[:3, 3]
    lines = ["reported_x,reported_y,reported_z,actual_x,actual_y,actual_z,set"]
    for i, (a, b) in enumerate(zip(rep, act, strict=True)):
        lines.append(",".join(repr(float(v)) for v in [*a, *b]) + ("," + ("fit" if i < 8 else "test")))
    (tmp_path / "p.csv").write_text("\n".join(lines) + "\n")
    assert main(["calibrate", "api", "--points", str(tmp_path / "p.csv"), "--json"]) == 0
    doc = _json(capsys)
    np.testing.assert_allclose(doc["c_T_ck"], T, atol=1e-9)
    assert len(doc["heldout_residual_mm"]) == 8 and max(doc["heldout_residual_mm"]) < 1e-6


def test_register_images_from_the_twin(capsys, tmp_path):
    from dvstear.camera.io import write_ros_camera
    from dvstear.sim import DVRKTwin, SimVideoSource
    from dvstear.sim.endoscope import EndoscopeConfig

    twin = DVRKTwin(task="wire-chaser", setup="B", endoscope=EndoscopeConfig(width=960, height=540))
    video = SimVideoSource(twin)
    for i in range(4):
        f = video.frame_at(twin.epoch_ns + i * 33_333_333, i)
        cv2.imwrite(str(tmp_path / f"left_{i}.png"), cv2.cvtColor(f.left, cv2.COLOR_RGB2BGR))
    video.stop()
    write_ros_camera(tmp_path / "left.yaml", video.cameras[0])
    rc = main(
        [
            "register",
            "--task",
            "wire-chaser",
            "--camera",
            str(tmp_path / "left.yaml"),
            "--images",
            str(tmp_path / "left_*.png"),
            "--json",
        ]
    )
    assert rc == 0
    doc = _json(capsys)
    dist, _ = transform_error(np.array(doc["c_T_s"]), twin.evaluation().lc_T_s(twin.epoch_ns))
    assert dist < 1.5e-3 and doc["frames"] == 4  # a task built with a lab's tolerances (realistic profile)


def test_errors_are_clear(capsys, tmp_path):
    assert main(["calibrate", "hand-eye", "--pairs", str(tmp_path / "none.csv")]) == 1
    assert "cannot read" in capsys.readouterr().err
    (tmp_path / "bad.csv").write_text("robot_x\n1\n")
    assert main(["calibrate", "hand-eye", "--pairs", str(tmp_path / "bad.csv")]) == 1
    assert "missing columns" in capsys.readouterr().err
