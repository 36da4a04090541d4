"""Live calibration collection (`dvstear calibrate collect`) on the twin, through the source interfaces."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.cli.main import main


@pytest.fixture
def rig(tmp_path):
    from dvstear.sim import DVRKTwin
    from dvstear.sim.endoscope import EndoscopeConfig
    from dvstear.sim.oracle import write_truth_rig

    twin = DVRKTwin(task="wire-chaser", setup="A", endoscope=EndoscopeConfig(width=640, height=360))
    return twin, write_truth_rig(twin, tmp_path / "rig")


@pytest.mark.slow
def test_collect_api_correction_saves_into_the_rig(rig, capsys):
    """Both corrections from the twin operator's touches (realistic profile: it misses, it varies its
    wrist); the pose-dependent one puts the held-out tips closer to the truth than the paper's."""
    from dvstear.calibration.rig import Rig
    from dvstear.chain import carry_c_T_ck

    _twin, r = rig
    assert main(["calibrate", "collect", "api", "--rig", str(r.path), "--psm", "PSM3"]) == 0
    out = capsys.readouterr().out
    assert "held-out error" in out and "pose-dependent" in out
    rig2 = Rig(r.path)
    assert rig2.correction_model("PSM3") == "pose"
    rigid, pose = rig2.correction("PSM3", "left", "rigid"), rig2.correction("PSM3", "left", "pose")
    assert rigid.cart_T_ecm is not None and pose.joint is not None
    # carrying to the ECM pose it was fitted at changes nothing
    np.testing.assert_allclose(
        carry_c_T_ck(rigid.c_T_ck, rigid.ecm_T_c, rigid.cart_T_ecm, rigid.cart_T_ecm), rigid.c_T_ck, atol=1e-12
    )
    import re

    for eye in ("left", "right"):
        m = re.search(rf"PSM3 {eye}: held-out error ([0-9.]+) mm rigid, ([0-9.]+) mm pose ", out)
        assert m, out
        rigid_mm, pose_mm = float(m.group(1)), float(m.group(2))
        assert pose_mm < rigid_mm and pose_mm < 2.0, (rigid_mm, pose_mm)


@pytest.mark.slow
def test_collect_hand_eye_saves_into_the_rig(rig, capsys):
    from dvstear.geometry.transforms import transform_error

    twin, r = rig
    assert main(["calibrate", "collect", "hand-eye", "--rig", str(r.path), "--poses", "8", "--test-poses", "3"]) == 0
    # against the hand-eye a perfect registration finds over the same ECM poses (the ECM's kinematic
    # error moves the best hand-eye millimetres off the camera's mounting on the scope)
    import dataclasses

    from dvstear.eval.twin_calibration import effective_hand_eye
    from dvstear.sim.calibration_script import tour_pose_stamps_ns, twin_ecm_tour

    toured = dataclasses.replace(twin, ecm_moves=twin_ecm_tour("A", 0, 11))  # the command's tour, 8 + 3 poses
    d, a = transform_error(r.ecm_T_c("left"), effective_hand_eye(toured, "left", tour_pose_stamps_ns(toured, 8)))
    # 8 poses, the realistic twin: its task built with a lab's tolerances biases each pose's
    # registration by up to a degree (measured 1.7 mm, 2.1 deg before the twin's ECM had a PSM's
    # physics; the paper on a real dVRK: 1.8 to 2.8 deg)
    assert d < 0.003 and np.degrees(a) < 3.0, (d, np.degrees(a))


def test_register_live_from_a_source(capsys):
    import json

    from dvstear.geometry.transforms import transform_error
    from dvstear.sim import DVRKTwin
    from dvstear.sim.endoscope import EndoscopeConfig

    assert main(["register", "--task", "wire-chaser", "--source", "sim", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    twin = DVRKTwin(task="wire-chaser", endoscope=EndoscopeConfig(width=960, height=540))
    d, a = transform_error(np.array(doc["c_T_s"]), twin.evaluation().lc_T_s(twin.epoch_ns))
    # the realistic twin's task is built with a lab's tolerances (measured 0.55 mm, 1.0 deg)
    assert d < 1.5e-3 and np.degrees(a) < 1.5, (d, np.degrees(a))
    with pytest.raises(SystemExit):
        main(["register", "--task", "wire-chaser"])  # neither files nor a source
    assert "--images (files) or --source" in capsys.readouterr().err
