"""Loading the dVRK's own files (../shared/data/dvrk-config) and the packaged defaults."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dvstear.errors import ConfigError
from dvstear.kinematics import (
    ARM_ALIASES,
    ECMKinematics,
    PSMKinematics,
    find_arm_file,
    load_arm,
    load_ecm,
    load_psm,
    load_suj,
    packaged_arm_names,
)
from dvstear.kinematics.jsonc import load_jsonc
from tests.conftest import shared_data


def test_every_shared_file_loads():
    root = shared_data("dvrk-config")
    files = sorted(root.rglob("*.json"))
    assert len(files) >= 14
    for path in files:
        data = load_jsonc(path)
        assert isinstance(data, dict), path
    for path in sorted((root / "arm").glob("*.json")):
        if path.name.startswith("suj"):
            suj = load_suj(path)
            assert set(suj.arms) == {"ECM", "PSM1", "PSM2", "PSM3"}
            for arm in suj.arms.values():
                pose = arm.fk()
                assert pose.shape == (4, 4) and np.isfinite(pose).all()
        else:
            model = load_arm(path)
            assert isinstance(model, PSMKinematics | ECMKinematics)
            assert np.isfinite(model.fk(np.zeros(model.n_joints))).all()


def test_shared_files_resolve_inside_their_share_tree():
    root = shared_data("dvrk-config")
    psm = load_psm(root / "arm" / "PSM_Si_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_420006.json")
    # kinematic and tool files come from the same share/ folder, not from the packaged copy
    assert Path(psm.tool.source).parent == root / "tool"
    assert psm.tool.key == "LARGE_NEEDLE_DRIVER:420006[1]" and psm.tool.version == 1
    assert psm.joint_names == ["yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw"]
    assert psm.tool.jaw_limits == pytest.approx((-0.349066, 1.39626))
    classic = load_psm(root / "arm" / "PSM_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_400006.json")
    assert classic.tool.jaw_limits == pytest.approx((-0.698132, 1.39626))
    assert classic.chain.links[3].d == pytest.approx(0.4162)


def test_packaged_defaults_match_the_dvrk_files():
    root = shared_data("dvrk-config")
    pairs = [
        ("psm-si", root / "arm" / "PSM_Si_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_420006.json"),
        ("psm-classic", root / "arm" / "PSM_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_400006.json"),
        ("ECM_KIN_SIMULATED_STRAIGHT", root / "arm" / "ECM_KIN_SIMULATED_STRAIGHT.json"),
        ("ECM_Si_KIN_SIMULATED_STRAIGHT", root / "arm" / "ECM_Si_KIN_SIMULATED_STRAIGHT.json"),
    ]
    rng = np.random.default_rng(3)
    for packaged, real in pairs:
        a, b = load_arm(packaged), load_arm(real)
        assert a.joint_names == b.joint_names
        np.testing.assert_array_equal(a.chain.lower, b.chain.lower)
        np.testing.assert_array_equal(a.chain.upper, b.chain.upper)
        for _ in range(20):
            q = rng.uniform(np.maximum(a.chain.lower, -3), np.minimum(a.chain.upper, 3))
            np.testing.assert_array_equal(a.fk(q), b.fk(q))
    for name in ("suj-si-simulated", "suj-simulated", "suj-fixed-simulated"):
        a, b = load_suj(name), load_suj(root / "arm" / f"{name}.json")
        assert a.generation == b.generation
        for arm in a.arms:
            np.testing.assert_array_equal(a[arm].fk(), b[arm].fk())


def test_aliases_and_names():
    for alias in ARM_ALIASES:
        assert find_arm_file(alias).is_file()
    assert "PSM_Si_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_420006" in packaged_arm_names()
    with pytest.raises(ConfigError, match='unknown arm "nope"'):
        find_arm_file("nope")
    with pytest.raises(ConfigError, match="file not found"):
        find_arm_file("/no/such/arm.json")


def _share(tmp_path: Path, arm: str, kinematic: str | None = None) -> Path:
    (tmp_path / "arm").mkdir()
    (tmp_path / "kinematic").mkdir()
    (tmp_path / "arm" / "X.json").write_text(arm)
    if kinematic is not None:
        (tmp_path / "kinematic" / "K.json").write_text(kinematic)
    return tmp_path / "arm" / "X.json"


def test_malformed_files_name_file_and_reason(tmp_path):
    path = _share(tmp_path, '{ "kinematic": "kinematic/K.json", // comment\n "tool": "LARGE_NEEDLE_DRIVER:420006" ')
    with pytest.raises(ConfigError, match=r"X\.json: not valid JSON \(line 2"):
        load_psm(path)


def test_missing_kinematic_file(tmp_path):
    path = _share(tmp_path, '{"kinematic": "kinematic/MISSING.json", "tool": "LARGE_NEEDLE_DRIVER:420006"}')
    with pytest.raises(ConfigError, match=r"X\.json: kinematic file \"kinematic/MISSING\.json\" not found"):
        load_psm(path)


def test_bad_link_fields(tmp_path):
    joint = '{"name": "yaw", "alpha": "x", "A": 0, "D": 0, "type": "revolute"}'
    kin = '{"DH": {"convention": "modified", "joints": [' + joint + "]}}"
    path = _share(tmp_path, '{"kinematic": "kinematic/K.json", "tool": "LARGE_NEEDLE_DRIVER:420006"}', kin)
    with pytest.raises(ConfigError, match=r"K\.json, DH joint 1: \"alpha\" must be a number"):
        load_psm(path)
    kin = '{"DH": {"joints": [{"alpha": 0, "A": 0, "D": 0, "type": "spherical"}]}}'
    (tmp_path / "kinematic" / "K.json").write_text(kin)
    with pytest.raises(ConfigError, match='must be "revolute" or "prismatic"'):
        load_psm(path)


def test_unknown_tool_and_missing_tool(tmp_path):
    root = find_arm_file("psm-si").parent.parent
    kin = (root / "kinematic" / "PSM_Si.json").read_text()
    path = _share(tmp_path, '{"kinematic": "kinematic/K.json", "tool": "NO_SUCH_TOOL:123456"}', kin)
    with pytest.raises(ConfigError, match=r"tool \"NO_SUCH_TOOL:123456\" is not listed"):
        load_psm(path)
    path.write_text('{"kinematic": "kinematic/K.json", "tool": "bad key"}')
    with pytest.raises(ConfigError, match="NAME:MODEL"):
        load_psm(path)
    path.write_text('{"kinematic": "kinematic/K.json", "tool_detection": "AUTOMATIC"}')
    with pytest.raises(ConfigError, match="tool_detection is AUTOMATIC"):
        load_psm(path)
    # the lab names the tool explicitly
    psm = load_psm(path, tool="LARGE_NEEDLE_DRIVER:420006")
    assert psm.n_joints == 6


def test_ecm_endoscope_validation(tmp_path):
    kin = (find_arm_file("ecm-si").parent.parent / "kinematic" / "ECM_Si.json").read_text()
    path = _share(tmp_path, '{"kinematic": "kinematic/K.json", "endoscope": "PERISCOPE"}', kin)
    with pytest.raises(ConfigError, match='endoscope type "PERISCOPE" is not supported'):
        load_ecm(path)
    assert load_ecm(path, endoscope="Si_HD_UP").endoscope == "Si_HD_UP"


def test_suj_validation(tmp_path):
    (tmp_path / "arm").mkdir()
    path = tmp_path / "arm" / "suj.json"
    path.write_text('{"arms": [{"name": "ECM", "DH": {"links": []}}]}')
    with pytest.raises(ConfigError, match="non-empty"):
        load_suj(path)
    path.write_text('{"nothing": 1}')
    with pytest.raises(ConfigError, match='missing "arms"'):
        load_suj(path)
