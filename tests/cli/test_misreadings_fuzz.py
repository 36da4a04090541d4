"""Property test (hypothesis): a hand-eye CSV read right gives the right hand-eye; each deliberate
misreading (quaternions w, x, y, z; millimetres) is refused with the matching message, never a
silent wrong result (issue 30)."""

from __future__ import annotations

import json

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dvstear.cli.main import main
from dvstear.geometry.transforms import transform_error
from tests.conftest import random_transform, write_hand_eye_pairs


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
