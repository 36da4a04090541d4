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


def test_collect_api_correction_saves_into_the_rig(rig, capsys):
    twin, r = rig
    truth = r.T_cor("PSM3", "left")
    assert main(["calibrate", "collect", "api", "--rig", str(r.path), "--psm", "PSM3"]) == 0
    out = capsys.readouterr().out
    assert "held-out error" in out
    # the corrections agree where they act: on the task's points seen from the left camera
    lc_T_s = twin.evaluation().lc_T_s(twin.epoch_ns)
    p = np.array([[*v, 1.0] for v in twin.task.fiducials.values()]) @ lc_T_s.T
    diff = np.linalg.norm((p @ r.T_cor("PSM3", "left").T - p @ truth.T)[:, :3], axis=1)
    assert diff.max() < 1.0e-3, diff.max()


@pytest.mark.slow
def test_collect_hand_eye_saves_into_the_rig(rig, capsys):
    from dvstear.geometry.transforms import transform_error

    twin, r = rig
    assert main(["calibrate", "collect", "hand-eye", "--rig", str(r.path), "--poses", "8", "--test-poses", "3"]) == 0
    d, a = transform_error(r.ecm_T_c("left"), twin.evaluation().ecm_T_lc)
    assert d < 0.003 and np.degrees(a) < 1.5, (d, np.degrees(a))


def test_register_live_from_a_source(capsys):
    import json

    from dvstear.geometry.transforms import transform_error
    from dvstear.sim import DVRKTwin
    from dvstear.sim.endoscope import EndoscopeConfig

    assert main(["register", "--task", "wire-chaser", "--source", "sim", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    twin = DVRKTwin(task="wire-chaser", endoscope=EndoscopeConfig(width=960, height=540))
    d, a = transform_error(np.array(doc["c_T_s"]), twin.evaluation().lc_T_s(twin.epoch_ns))
    assert d < 1e-3 and np.degrees(a) < 0.2, (d, np.degrees(a))
    with pytest.raises(SystemExit):
        main(["register", "--task", "wire-chaser"])  # neither files nor a source
    assert "--images (files) or --source" in capsys.readouterr().err
