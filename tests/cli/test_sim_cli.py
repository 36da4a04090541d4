"""`dvstear sim snapshot` and `dvstear sim errors` from the command line."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dvstear.cli.main import main


def test_snapshot_writes_images_and_truth(tmp_path, capsys):
    out = tmp_path / "snap"
    rc = main(
        [
            "sim",
            "snapshot",
            "--task",
            "pick-and-place",
            "--setup",
            "B",
            "--out",
            str(out),
            "--resolution",
            "960x540",
            "--time",
            "12",
        ]
    )
    assert rc == 0
    assert "wrote" in capsys.readouterr().out
    left = cv2.imread(str(out / "left.png"))
    right = cv2.imread(str(out / "right.png"))
    assert left.shape == (540, 960, 3) and right.shape == (540, 960, 3)
    assert not np.array_equal(left, right)
    truth = json.loads((out / "truth.json").read_text())
    assert truth["setup"] == "B" and truth["task"] == "pick-and-place" and abs(truth["time_s"] - 12) < 1e-9
    assert set(truth["psms"]) == {"PSM1", "PSM3"}
    assert set(truth["marker_corners_px"]["left"]) == {str(i) for i in range(10, 16)}
    assert np.array(truth["lc_T_s"]).shape == (4, 4)


def test_snapshot_rejects_a_time_outside_the_run(tmp_path, capsys):
    import pytest

    with pytest.raises(SystemExit) as exc:
        main(["sim", "snapshot", "--out", str(tmp_path), "--time", "999"])
    assert exc.value.code == 2
    assert "--time must be within" in capsys.readouterr().err


@pytest.mark.slow
def test_errors_json(capsys):
    assert main(["sim", "errors", "--setup", "C", "--task", "wire-chaser", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {a["arm"] for a in doc["arms"]} == {"PSM1", "PSM3"}
    for arm in doc["arms"]:
        assert 10 <= arm["l2_mm_mean"] <= 50


def test_calibration_images_calibrate_back_to_the_truth(tmp_path, capsys):
    out = tmp_path / "cal"
    assert main(["sim", "calibration-images", "--out", str(out), "--views", "10", "--resolution", "960x540"]) == 0
    truth = json.loads((out / "truth.json").read_text())
    from dvstear.sim.calibration_views import BoardSpec, find_corners

    board = BoardSpec(9, 6, 0.003)
    obj, img = [], []
    for i in range(10):
        rgb = cv2.cvtColor(cv2.imread(str(out / f"left_{i:02d}.png")), cv2.COLOR_BGR2RGB)
        corners = find_corners(rgb, board)
        assert corners is not None, f"board not found in view {i}"
        obj.append(board.board_points().astype(np.float32))
        img.append(corners.astype(np.float32))
    rms, K, _, _, _ = cv2.calibrateCamera(obj, img, (960, 540), None, None)
    K_true = np.array(truth["cameras"]["left"]["K"])
    assert rms < 0.15
    np.testing.assert_allclose(K[:2, :], K_true[:2, :], atol=2.0)  # pixels
