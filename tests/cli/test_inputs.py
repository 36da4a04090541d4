"""Inputs checked for what they mean, not only their shape (issue 14): each defect as a user met it,
reproduced through the command line, now refused with a message that says what is wrong."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from dvstear.calibration.rig import Rig, RigError
from dvstear.cli.main import main
from dvstear.geometry import invert, pq_xyzw_from_transform
from dvstear.tasks.definition import TaskError, load_task, task_from_dict
from tests.conftest import random_transform


def _pairs(path, rng, order="xyzw"):
    from dvstear.cli.calibrate import HAND_EYE_COLUMNS

    X = random_transform(rng, 0.01)
    Y = random_transform(rng, 0.3)
    hand = [random_transform(rng, 0.2) for _ in range(15)]
    lines = [",".join(HAND_EYE_COLUMNS)]
    for h in hand:
        c = invert(X) @ invert(h) @ Y
        row = []
        for T in (h, c):
            t, q = pq_xyzw_from_transform(T)
            row += [*t, *(q if order == "xyzw" else np.r_[q[3], q[:3]])]
        lines.append(",".join(repr(float(v)) for v in row))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.slow
def test_hand_eye_pairs_in_wxyz_order_are_refused_with_a_hint(tmp_path, capsys, rng):
    _pairs(tmp_path / "wxyz.csv", rng, order="wxyz")
    assert main(["calibrate", "hand-eye", "--pairs", str(tmp_path / "wxyz.csv")]) == 2  # implausible: refused
    err = capsys.readouterr().err
    assert "w, x, y, z order" in err and "qx, qy, qz, qw" in err
    _pairs(tmp_path / "xyzw.csv", rng)
    assert main(["calibrate", "hand-eye", "--pairs", str(tmp_path / "xyzw.csv")]) == 0


def test_hand_eye_pairs_in_millimetres_are_refused(tmp_path, capsys, rng):
    _pairs(tmp_path / "m.csv", rng)
    lines = (tmp_path / "m.csv").read_text().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        v = [float(x) for x in line.split(",")]
        for i in (0, 1, 2, 7, 8, 9):
            v[i] *= 1000.0
        out.append(",".join(map(repr, v)))
    (tmp_path / "mm.csv").write_text("\n".join(out) + "\n")
    assert main(["calibrate", "hand-eye", "--pairs", str(tmp_path / "mm.csv")]) == 1
    assert "millimetres" in capsys.readouterr().err


def _task_doc():
    return yaml.safe_load(yaml.safe_dump(load_task("wire-chaser").raw))


def test_a_task_in_millimetres_names_the_unit():
    doc = _task_doc()
    for m in doc["aruco"]["markers"]:
        m["corners"] = [[c * 1000.0 for c in p] for p in m["corners"]]
    with pytest.raises(TaskError, match=r"millimetres"):
        task_from_dict(doc, "mm.yaml")


def test_typo_keys_in_a_task_file_name_the_nearest_key():
    doc = _task_doc()
    doc["fiducals"] = doc.pop("fiducials")
    with pytest.raises(TaskError, match='"fiducals" \\(did you mean "fiducials"\\?\\)'):
        task_from_dict(doc, "typo.yaml")
    doc = _task_doc()
    doc["wire_chaser"]["ring"]["major_radus"] = doc["wire_chaser"]["ring"].pop("major_radius")
    with pytest.raises(TaskError, match=r"wire_chaser\.ring.*major_radius"):
        task_from_dict(doc, "typo.yaml")


def test_typo_keys_in_a_rig_file(tmp_path):
    rig = Rig(tmp_path / "rig")
    rig.save_video_latency(50_000_000, "test", {})
    (tmp_path / "rig" / "timing.yaml").write_text("video_latncy_ns: 50000000\n")
    with pytest.raises(RigError, match='did you mean "video_latency_ns"'):
        rig.video_latency_ns()


def test_a_rig_folder_that_does_not_exist_is_not_told_to_recalibrate(tmp_path):
    with pytest.raises(RigError, match="no such rig folder"):
        Rig(tmp_path / "rgi").ecm_T_c("left")


def test_fk_outside_the_joint_limits_is_refused_with_the_limit(capsys):
    assert main(["kinematics", "fk", "--arm", "psm-classic", "--joints", "10,10,5,10,10,10"]) == 1
    err = capsys.readouterr().err
    assert "insertion = 5 m outside [0, 0.24]" in err and "--outside-limits" in err
    assert main(["kinematics", "fk", "--arm", "psm-classic", "--joints", "10,10,5,10,10,10", "--outside-limits"]) == 0
    assert "OUTSIDE THE JOINT LIMITS" in capsys.readouterr().out
    assert main(["kinematics", "fk", "--arm", "psm-classic", "--joints", "0,0,0.1,0,0,0"]) == 0


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--square", "nan"], "--square: nan is not a usable number"),
        (["--square", "inf"], "--square: inf is not a usable number"),
        (["--square", "25", "--rig", "RIG"], "a rig is in metres"),
        (["--square", "0.01", "--charuco"], "needs its marker size: give --marker"),
    ],
)
def test_board_sizes(tmp_path, capsys, extra, message):
    extra = [str(tmp_path / "rig") if a == "RIG" else a for a in extra]
    rc = main(["calibrate", "camera", "--board", "9x6", *extra, "--images", str(tmp_path / "none*.png")])
    assert rc in (1, 2)
    assert message in capsys.readouterr().err


def test_api_points_with_an_unknown_set_and_collinear_points(tmp_path, capsys):
    lines = ["reported_x,reported_y,reported_z,actual_x,actual_y,actual_z,set"]
    rng = np.random.default_rng(1)
    for i in range(8):
        p = rng.uniform(-0.04, 0.04, 3)
        lines.append(",".join(repr(float(v)) for v in [*p, *p]) + ("," + ("fit" if i < 4 else "tset")))
    (tmp_path / "p.csv").write_text("\n".join(lines) + "\n")
    assert main(["calibrate", "api", "--points", str(tmp_path / "p.csv")]) == 1
    assert "set 'tset' is neither fit nor test (did you mean 'test'?)" in capsys.readouterr().err
    lines = ["reported_x,reported_y,reported_z,actual_x,actual_y,actual_z"]
    for i in range(6):
        p = np.array([0.01 * i, 0.0, 0.0])
        lines.append(",".join(repr(float(v)) for v in [*p, *p]))
    (tmp_path / "line.csv").write_text("\n".join(lines) + "\n")
    assert main(["calibrate", "api", "--points", str(tmp_path / "line.csv")]) == 1
    err = capsys.readouterr().err
    assert "lie on a line" in err and "re-touch" not in err
