"""Property test (hypothesis): a hand-eye CSV read right gives the right hand-eye; each deliberate
misreading (quaternions w, x, y, z; millimetres) is refused with the matching message, never a
silent wrong result (issue 30)."""

from __future__ import annotations

import json

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dvstear.cli.calibrate import HAND_EYE_COLUMNS
from dvstear.cli.main import main
from dvstear.geometry.transforms import invert, pq_xyzw_from_transform, transform_error
from tests.conftest import random_transform


def _write(path, rng, X, misreading: str) -> None:
    Y = random_transform(rng, 0.3)
    lines = [",".join(HAND_EYE_COLUMNS)]
    for _ in range(12):
        h = random_transform(rng, 0.2)
        row = []
        for T in (h, invert(X) @ invert(h) @ Y):
            t, q = pq_xyzw_from_transform(T)
            if misreading == "wxyz":
                q = np.r_[q[3], q[:3]]
            if misreading == "mm":
                t = t * 1000.0
            row += [*t, *q]
        lines.append(",".join(repr(float(v)) for v in row))
    path.write_text("\n".join(lines) + "\n")


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), misreading=st.sampled_from(["none", "wxyz", "mm"]))
def test_a_hand_eye_csv_is_read_right_or_refused_with_its_misreading_named(tmp_path, capsys, seed, misreading):
    rng = np.random.default_rng(seed)
    X = random_transform(rng, 0.01)
    f = tmp_path / f"pairs_{seed}_{misreading}.csv"
    _write(f, rng, X, misreading)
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
