"""A lab's files of pose pairs and point pairs: read, and checked for what they mean.

The hand-eye's CSV (``robot_x..robot_qw, target_x..target_qw``: metres, quaternions x, y, z, w) and
the API correction's (``reported_x..actual_z[,set]``: metres, camera frame). Misreadings are caught
here, where they enter: positions in millimetres, quaternions that are not unit, quaternions in
w, x, y, z order (the most common mistake with poses from another tool: both orders are fitted and
the one that fits is named), before an estimate is judged (:mod:`dvstear.calibration.plausibility`).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dvstear.calibration import plausibility
from dvstear.calibration.handeye import HandEyeResult, hand_eye
from dvstear.calibration.plausibility import ImplausibleError
from dvstear.errors import DvstearError
from dvstear.geometry.transforms import transform_from_pq_xyzw

Array = NDArray[np.float64]

__all__ = ["API_COLUMNS", "HAND_EYE_COLUMNS", "hand_eye_from_csv", "read_api_points", "read_table"]

#: positions beyond this from the robot's base are not a dVRK's (m)
DVRK_REACH_M = 3.0

HAND_EYE_COLUMNS = [f"robot_{k}" for k in ("x", "y", "z", "qx", "qy", "qz", "qw")] + [
    f"target_{k}" for k in ("x", "y", "z", "qx", "qy", "qz", "qw")
]
API_COLUMNS = ["reported_x", "reported_y", "reported_z", "actual_x", "actual_y", "actual_z"]


def read_table(path: Path, columns: list[str]) -> tuple[Array, list[dict[str, str]]]:
    """The numeric ``columns`` of a CSV file with a header (and its rows as text, for other columns)."""
    try:
        rows = list(csv.DictReader(path.read_text(encoding="utf-8").splitlines()))
    except OSError as exc:
        raise DvstearError(f"{path}: cannot read ({exc.strerror})") from exc
    if not rows:
        raise DvstearError(f"{path}: no data rows")
    missing = [c for c in columns if c not in rows[0]]
    if missing:
        raise DvstearError(f"{path}: missing columns {', '.join(missing)}")
    try:
        data = np.array([[float(r[c]) for c in columns] for r in rows])
    except ValueError as exc:
        raise DvstearError(f"{path}: not a number ({exc})") from exc
    if not np.isfinite(data).all():
        raise DvstearError(f"{path}: NaN or infinite values")
    return data, rows


def read_api_points(path: Path) -> tuple[Array, list[dict[str, str]]]:
    """``calibrate api``'s points (reported then actual, metres) and the rows; millimetres refused."""
    data, rows = read_table(path, API_COLUMNS)
    far = float(np.abs(data).max())
    if far > DVRK_REACH_M:
        raise DvstearError(
            f"{path}: points reach {far:g}, more than a dVRK's 3 m: points are in metres "
            f"(in millimetres this would be {far / 1000:g} m)"
        )
    return data, rows


def hand_eye_from_csv(
    path: Path,
    eye_to_hand: bool = False,
    threshold_mm: float = 5.0,
    threshold_deg: float = 1.5,
    camera_at_the_scope_tip: bool = False,
    accept_implausible: bool = False,
) -> tuple[HandEyeResult, Array]:
    """The hand-eye of a CSV of pose pairs, and the robot poses read: its units and quaternion order
    checked, the estimate judged (``camera_at_the_scope_tip``: the ECM's camera, whose translation
    is checked too). Raises :class:`~dvstear.calibration.plausibility.ImplausibleError` (exit 2)
    naming the quaternion order when the other order is what fits."""
    data, _ = read_table(path, HAND_EYE_COLUMNS)
    for name, cols in (("robot", slice(0, 3)), ("target", slice(7, 10))):
        far = float(np.abs(data[:, cols]).max())
        if far > DVRK_REACH_M:
            raise DvstearError(
                f"{path}: {name} translations reach {far:g}, more than a dVRK's 3 m: poses are in metres "
                f"(in millimetres this would be {far / 1000:g} m)"
            )
    for name, cols in (("robot", slice(3, 7)), ("target", slice(10, 14))):
        norms = np.linalg.norm(data[:, cols], axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-3):
            k = int(np.argmax(np.abs(norms - 1.0)))
            raise DvstearError(f"{path}: row {k + 1}: the {name} quaternion has norm {norms[k]:.4f}, not 1")

    def fit(order: str) -> tuple[Array, Array, HandEyeResult]:
        q = [3, 4, 5, 6] if order == "xyzw" else [4, 5, 6, 3]  # wxyz columns read as x, y, z, w
        robot = transform_from_pq_xyzw(data[:, 0:3], data[:, q])
        target = transform_from_pq_xyzw(data[:, 7:10], data[:, [i + 7 for i in q]])
        return (
            robot,
            target,
            hand_eye(
                robot,
                target,
                eye_to_hand=eye_to_hand,
                threshold_mm=threshold_mm,
                threshold_deg=threshold_deg,
            ),
        )

    try:
        robot, _target, result = fit("xyzw")
    except DvstearError as first:
        # nothing agrees read as the columns say: is it the other quaternion order?
        try:
            _, _, other = fit("wxyz")
        except DvstearError:
            raise first from None
        raise ImplausibleError(
            f"{path}: read as the columns say (qx, qy, qz, qw) no poses agree ({first}); read as w, x, y, z "
            f"the fit leaves {other.rms_mm:.2f} mm RMS: the quaternions look like w, x, y, z order. Write them as "
            "qx, qy, qz, qw (ROS's order) and run again"
        ) from None
    if result.rms_mm > 10.0 or len(result.inlier_poses) < 0.8 * len(robot):
        # implausible for a dVRK: try the other quaternion order before fitting garbage
        swapped: HandEyeResult | None
        try:
            _, _, swapped = fit("wxyz")
        except DvstearError:
            swapped = None
        if (
            swapped is not None
            and swapped.rms_mm < 0.2 * result.rms_mm
            and len(swapped.inlier_poses) >= len(result.inlier_poses)
        ):
            other = swapped
            raise ImplausibleError(
                f"{path}: the quaternions look like w, x, y, z order: read as the columns say "
                f"(qx, qy, qz, qw) the fit leaves {result.rms_mm:.1f} mm RMS, read as w, x, y, z "
                f"{other.rms_mm:.2f} mm. Write them as qx, qy, qz, qw (ROS's order) and run again"
            )
    verdict = plausibility.hand_eye(result.hand_T_cam, result.rms_mm, eye_to_hand=not camera_at_the_scope_tip)
    if not verdict.ok and not accept_implausible:
        # name the quaternion order when the other one is the answer
        try:
            _, _, other = fit("wxyz")
            if other.rms_mm < 0.5 * result.rms_mm:
                verdict.causes.insert(
                    0,
                    f"the quaternions in w, x, y, z order (read so, the fit leaves {other.rms_mm:.1f} mm RMS): "
                    "write them as qx, qy, qz, qw",
                )
        except DvstearError:
            pass
    plausibility.refuse(verdict, accept_implausible)
    return result, robot
