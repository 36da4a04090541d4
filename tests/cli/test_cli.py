"""The command line, driven through main(argv) and, once, as the installed console script."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dvstear.cli.main import main
from dvstear.kinematics import load_psm
from tests.conftest import shared_data


def _json_lines(capsys):
    return [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.strip()]


def test_fk_json_check_values(capsys):
    assert main(["kinematics", "fk", "--arm", "psm-classic", "--joints", "0,0,0.1,0,0,0", "--json"]) == 0
    (obj,) = _json_lines(capsys)
    assert set(obj) == {"matrix", "translation_m", "quat_xyzw"}
    np.testing.assert_allclose(obj["translation_m"], [0, 0, -0.0935], atol=1e-5)
    np.testing.assert_allclose(np.array(obj["matrix"])[:3, :3], [[0, 1, 0], [1, 0, 0], [0, 0, -1]], atol=2e-5)
    q = obj["quat_xyzw"]
    assert abs(np.linalg.norm(q) - 1) < 1e-12


def test_fk_with_negative_joints_and_real_file(capsys):
    path = shared_data("dvrk-config", "arm", "PSM_Si_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_420006.json")
    assert main(["kinematics", "fk", "--arm", str(path), "--joints", "-0.1,0.2,0.12,-0.3,0.1,-0.2", "--json"]) == 0
    (obj,) = _json_lines(capsys)
    expected = load_psm(path).fk([-0.1, 0.2, 0.12, -0.3, 0.1, -0.2])
    np.testing.assert_allclose(obj["matrix"], expected, atol=1e-12)


@pytest.mark.parametrize(
    "header",
    [
        "q1,q2,q3,q4,q5,q6",
        "yaw,pitch,insertion,roll,wrist_pitch,wrist_yaw",
        "outer_yaw,outer_pitch,outer_insertion,outer_roll,wrist_pitch,wrist_yaw",
        "outer_yaw, outer_pitch, outer_insertion, outer_roll, outer_wrist_pitch, outer_wrist_yaw",  # dVRK 2.2
    ],
)
def test_fk_joints_file(tmp_path, capsys, header):
    rows = np.array([[0, 0, 0.1, 0, 0, 0], [0.1, -0.2, 0.15, 0.3, 0.2, -0.1], [-0.5, 0.4, 0.05, 1.0, -0.8, 0.6]])
    csv = tmp_path / "joints.csv"
    csv.write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    assert main(["kinematics", "fk", "--arm", "psm-si", "--joints-file", str(csv), "--json"]) == 0
    objs = _json_lines(capsys)
    psm = load_psm("psm-si")
    assert len(objs) == 3
    for obj, q in zip(objs, rows, strict=True):
        np.testing.assert_allclose(obj["matrix"], psm.fk(q), atol=1e-12)


def test_fk_ecm_suj_and_text(capsys):
    assert main(["kinematics", "fk", "--arm", "ecm-si", "--joints", "0,0,0.1,0"]) == 0
    out = capsys.readouterr().out
    assert "translation" in out and "quaternion" in out
    assert (
        main(["kinematics", "fk", "--arm", "suj-si", "--suj-arm", "PSM3", "--joints", "0.2,1.6,0.05,1.4,0.4", "--json"])
        == 0
    )
    (obj,) = _json_lines(capsys)
    assert np.isfinite(obj["matrix"]).all()


def test_ik_round_trip(capsys):
    psm = load_psm("psm-si")
    q = np.array([0.2, -0.3, 0.14, 0.5, -0.4, 0.3])
    pose = psm.fk(q)
    pose_arg = ",".join(repr(float(v)) for v in pose.reshape(-1))
    assert main(["kinematics", "ik", "--arm", "psm-si", "--pose", pose_arg, "--json"]) == 0
    (obj,) = _json_lines(capsys)
    np.testing.assert_allclose(obj["joints"], q, atol=1e-8)
    assert obj["names"][2] == "insertion"
    assert main(["kinematics", "ik", "--arm", "psm-si", "--pose", "0,0,-0.0935,0.70710678,0.70710678,0,0"]) == 0
    assert "insertion =  0.1000" in capsys.readouterr().out


def test_errors_are_one_line(capsys):
    assert main(["kinematics", "ik", "--arm", "psm-si", "--pose", "0,0,-0.6,0.70710678,0.70710678,0,0"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("dvstear: error: pose out of reach") and err.count("\n") == 1
    assert main(["kinematics", "fk", "--arm", "nope", "--joints", "0"]) == 1
    assert "unknown arm" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["kinematics", "fk", "--arm", "psm-si", "--joints", "0,0,0.1"])
    assert exc.value.code == 2
    assert "has 6 joints" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["kinematics", "fk", "--arm", "psm-si", "--joints", "a,b"])


def test_joints_file_errors(tmp_path, capsys):
    csv = tmp_path / "bad.csv"
    csv.write_text("a,b,c\n1,2,3\n")
    assert main(["kinematics", "fk", "--arm", "psm-si", "--joints-file", str(csv)]) == 1
    assert "header must be q1,q2" in capsys.readouterr().err
    csv.write_text("q1,q2,q3,q4,q5,q6\n0,0,x,0,0,0\n")
    assert main(["kinematics", "fk", "--arm", "psm-si", "--joints-file", str(csv)]) == 1
    assert "line 2: expected 6 numbers" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_smoke(capsys, tmp_path):
    assert main(["demo", "--walkthrough", "--samples", "50", "--no-render", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "consistent" in out and "max |IK(FK(q)) - q|" in out
    assert "setup C: reported-vs-true" in out and "collision circuit on /dev/pts/" in out


def test_console_script_installed():
    exe = Path(sys.executable).parent / "dvstear"
    assert exe.is_file(), f"console script missing: {exe} (is the package installed in this environment?)"
    result = subprocess.run([str(exe), "kinematics", "arms"], capture_output=True, text=True, check=True)
    assert "psm-si" in result.stdout
