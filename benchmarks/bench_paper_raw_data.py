"""The paper's Table V from its own raw data, and what its error is made of (issue 28, item 3).

The paper's authors published their code and data (github.com/AlexandreBanks6/ExpertPlaybackApp).
Its ``resources/validation/camToScene/DecData/cam_to_scene_{multiple,single}_{left,right}.csv``
hold, per trial, the NDI tracker's pose of its rigid body (mm) and the one-eye registration's
``c_T_s`` (m); the paper's MATLAB analysis compares each trial's motion from the first trial, the
tracker's through the CAD's ``track_T_s``. This script:

1. computes the paper's metric on those files (the ten-frame sets are the paper's Table V:
   left 6.56 +- 3.61 mm, 2.84 deg; right 9.94 +- 4.50 mm, 7.40 deg);
2. measures the motions (turn and shift from the base pose, the target's distance): the
   protocol the twin's Table V follows (``dvstear.eval.paper.table_v_motions``);
3. fits the ``track_T_s`` that best explains the tracker's motions against the registrations'
   (``A X = X B`` over every pair of trials, robust loss) and reports how far it is from the CAD's
   and what the metric gives with it: the error the CAD mount (and marker map) puts in the
   comparison, and what is left for the registration.

Run: .venv/bin/python benchmarks/bench_paper_raw_data.py --data PATH
(``PATH``: the ``resources/validation/camToScene/DecData`` folder of a clone of that repository,
or ``DVSTEAR_PAPER_DATA``). No data is shipped with dvstear.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dvstear.eval.paper import table_v_trials

#: the CAD's ``track_T_s`` in the paper's analysis (``NDI_T_ARUCO_RIGID_TRANSFORM``, m)
CAD_TRACK_T_S = np.array(
    [[0.0, 0.0, -1.0, 0.0745744], [1.0, 0.0, 0.0, -0.05207], [0.0, -1.0, 0.0, -0.0485902], [0.0, 0.0, 0.0, 1.0]]
)
FILES = ("multiple_left", "multiple_right", "single_left", "single_right")


def _homo(values: list[str], scale: float) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    T = np.eye(4)
    T[:3, 3] = a[:3] * scale
    u, _, vt = np.linalg.svd(a[3:12].reshape(3, 3))  # the CSV's 8 digits: re-orthonormalised
    T[:3, :3] = u @ vt
    return T


def load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(tracker poses, registrations) per trial, metres."""
    with path.open() as f:
        rows = list(csv.reader(f))[1:]
    tracker = [_homo([v.strip() for v in r[4:16]], 1e-3) for r in rows]
    seen = [_homo([v.strip() for v in r[18:30]], 1.0) for r in rows]
    return np.array(tracker), np.array(seen)


def metric(tracker: np.ndarray, seen: np.ndarray, track_T_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's Table V (``dvstear.eval.paper.table_v_trials``, the twin's own): per trial after
    the first, |x|,|y|,|z| (mm) and the angle (deg), the tracker's poses through ``track_T_s``."""
    ax, _, ang = table_v_trials(list(seen), [T @ track_T_s for T in tracker])
    return ax, ang


def fit_mount(tracker: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """The ``track_T_s`` that makes the tracker's motions the registrations' (every pair of trials;
    mm and 0.01 rad weighted alike; a soft-L1 loss keeps a bad trial from pulling it)."""
    inv = np.linalg.inv
    pairs = [(i, j) for i in range(len(tracker)) for j in range(i + 1, len(tracker))]

    def pose(p: np.ndarray) -> np.ndarray:
        X = np.eye(4)
        X[:3, :3] = Rotation.from_rotvec(p[:3]).as_matrix()
        X[:3, 3] = p[3:]
        return X

    def residual(p: np.ndarray) -> np.ndarray:
        X = pose(p)
        r = []
        for i, j in pairs:
            a = inv(tracker[i] @ X) @ tracker[j] @ X
            b = inv(seen[i]) @ seen[j]
            r.extend((a[:3, 3] - b[:3, 3]) * 1e3)
            r.extend(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec() * 100.0)
        return np.asarray(r)

    p0 = np.r_[Rotation.from_matrix(CAD_TRACK_T_S[:3, :3]).as_rotvec(), CAD_TRACK_T_S[:3, 3]]
    return pose(least_squares(residual, p0, loss="soft_l1", f_scale=3.0).x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get("DVSTEAR_PAPER_DATA"), help="the DecData folder")
    args = ap.parse_args()
    if not args.data or not Path(args.data).is_dir():
        sys.exit(
            "the paper's raw data is not here: clone github.com/AlexandreBanks6/ExpertPlaybackApp and pass "
            "--data .../resources/validation/camToScene/DecData (or set DVSTEAR_PAPER_DATA)"
        )
    print(f"{'set':15s} {'n':>3s}  {'|x| |y| |z| mm':>17s}  {'L2 mm':>12s}  {'deg':>5s}   motions: turn deg, shift mm, "
          f"distance mm   fitted track_T_s: off the CAD, L2 mm, deg")  # fmt: skip
    for name in FILES:
        path = Path(args.data) / f"cam_to_scene_{name}.csv"
        if not path.is_file():
            print(f"{name:15s} missing: {path}")
            continue
        tracker, seen = load(path)
        d, ang = metric(tracker, seen, CAD_TRACK_T_S)
        l2 = np.linalg.norm(d, axis=1)
        moves = [np.linalg.inv(seen[0]) @ s for s in seen[1:]]
        turn = np.degrees([Rotation.from_matrix(m[:3, :3]).magnitude() for m in moves])
        shift = np.array([np.linalg.norm(m[:3, 3]) for m in moves]) * 1e3
        X = fit_mount(tracker, seen)
        d2, ang2 = metric(tracker, seen, X)
        off = np.linalg.inv(CAD_TRACK_T_S) @ X
        print(
            f"{name:15s} {len(tracker):3d}  {d[:, 0].mean():5.2f} {d[:, 1].mean():5.2f} {d[:, 2].mean():5.2f}  "
            f"{l2.mean():5.2f} +- {l2.std(ddof=1):4.2f}  {ang.mean():5.2f}   "
            f"{turn.mean():4.1f} (max {turn.max():4.1f}), {shift.mean():5.1f} (max {shift.max():5.1f}), "
            f"{seen[:, 2, 3].mean() * 1e3:4.0f}   {np.linalg.norm(off[:3, 3]) * 1e3:5.1f} mm "
            f"{np.degrees(Rotation.from_matrix(off[:3, :3]).magnitude()):4.2f} deg, "
            f"{np.linalg.norm(d2, axis=1).mean():5.2f}, {ang2.mean():5.2f}"
        )
    print("paper, Table V: left 4.34 0.99 3.73, 6.56 +- 3.61 mm, 2.84 deg; right 4.39 1.07 7.96, 9.94 +- 4.50, 7.40")


if __name__ == "__main__":
    main()
