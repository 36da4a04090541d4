"""Property test (hypothesis): a hand-eye CSV read right gives the right hand-eye; each deliberate
misreading (quaternions w, x, y, z; millimetres) is refused with the matching message, never a
silent wrong result (issue 30)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dvstear.cli.main import main
from dvstear.geometry.transforms import transform_error
from tests.conftest import random_transform, write_hand_eye_pairs


@pytest.mark.slow
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), misreading=st.sampled_from(["none", "wxyz", "mm"]))
def test_a_hand_eye_csv_is_read_right_or_refused_with_its_misreading_named(tmp_path, capsys, seed, misreading):
    rng = np.random.default_rng(seed)
    X = random_transform(rng, 0.01)
    f = tmp_path / f"pairs_{seed}_{misreading}.csv"
    write_hand_eye_pairs(f, rng, X, misreading=misreading)
    capsys.readouterr()
    rc = main(["calibrate", "hand-eye", "--pairs", str(f), "--json"])
    out, err = capsys.readouterr()
    if misreading == "none":
        assert rc == 0, err
        mm, rad = transform_error(np.asarray(json.loads(out)["ecm_T_c"]), X)
        assert mm < 1e-6 and rad < 1e-6
    else:
        assert rc in (1, 2), (misreading, out)
        assert {"wxyz": "w, x, y, z", "mm": "millimetres"}[misreading] in err, err


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), misreading=st.sampled_from(["none", "mm"]))
def test_an_api_points_csv_is_read_right_or_refused_with_its_misreading_named(tmp_path, capsys, seed, misreading):
    """Touches 20-60 mm off from their reported points (the setup joints' errors): read right, the
    correction is exact; in millimetres, refused with the unit named."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(size=3) * np.radians(3.0)).as_matrix()
    t = rng.uniform(-0.03, 0.03, 3)
    reported = rng.uniform([-0.06, -0.06, -0.16], [0.06, 0.06, -0.06], size=(12, 3))
    actual = reported @ R.T + t
    scale = 1000.0 if misreading == "mm" else 1.0
    f = tmp_path / f"points_{seed}_{misreading}.csv"
    rows = ["reported_x,reported_y,reported_z,actual_x,actual_y,actual_z,set"]
    rows += [
        ",".join(repr(float(v) * scale) for v in (*r, *a)) + (",fit" if k < 8 else ",test")
        for k, (r, a) in enumerate(zip(reported, actual, strict=True))
    ]
    f.write_text("\n".join(rows) + "\n")
    capsys.readouterr()
    rc = main(["calibrate", "api", "--points", str(f), "--json"])
    out, err = capsys.readouterr()
    if misreading == "none":
        assert rc == 0, err
        T = np.asarray(json.loads(out)["c_T_ck"])
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-9)
        np.testing.assert_allclose(T[:3, 3], t, atol=1e-9)
    else:
        assert rc in (1, 2) and "millimetres" in err, err


def test_an_ik_pose_with_its_quaternion_in_wxyz_order_is_named():
    """A pose out of reach as x, y, z, qx, qy, qz, qw but within reach read as w, x, y, z: the error
    names the order and gives the pose rewritten (a pose reachable both ways cannot be told apart)."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "dvstear.cli.main", "kinematics", "ik", "--arm", "psm-si", "--pose",
         "0,0,-0.0935,0,0.7071068,0.7071068,0"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2
    assert "looks like w, x, y, z order" in out.stderr and "--pose 0.0,0.0,-0.0935,0.7071068,0.7071068,0.0,0.0" in (
        out.stderr
    )
