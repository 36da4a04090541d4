"""Helpers shared by the CLI commands: number lists, pose dicts, JSON printing."""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from dvstear.errors import DvstearError
from dvstear.geometry.transforms import check_transform, pq_xyzw_from_transform, transform_from_pq_xyzw


class UsageError(DvstearError):
    """Bad command-line input (reported as one line, exit code 2)."""


def parse_numbers(text: str, what: str) -> np.ndarray:
    """``"0.1, -0.2,3"`` -> array; raises :class:`UsageError` naming ``what`` on bad input."""
    parts = [p for p in text.replace(";", ",").replace(" ", ",").split(",") if p]
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise UsageError(f'{what}: expected comma-separated numbers, got "{text}"') from None
    if values.size == 0 or not np.isfinite(values).all():
        raise UsageError(f'{what}: expected finite numbers, got "{text}"')
    return values


def parse_pose(text: str) -> np.ndarray:
    """A pose as ``x,y,z,qx,qy,qz,qw`` (metres, quaternion xyzw) or 16 numbers of a row-major 4x4."""
    values = parse_numbers(text, "--pose")
    if values.size == 7:
        return transform_from_pq_xyzw(values[:3], values[3:])
    if values.size == 16:
        return check_transform(values.reshape(4, 4), name="--pose")
    raise UsageError(f"--pose: expected 7 numbers (x,y,z,qx,qy,qz,qw) or 16 (4x4 row-major), got {values.size}")


def pose_dict(a_T_b: ArrayLike) -> dict[str, Any]:
    """``{"matrix": 4x4, "translation_m": [x, y, z], "quat_xyzw": [x, y, z, w]}``."""
    arr = np.asarray(a_T_b, dtype=np.float64)
    t, q = pq_xyzw_from_transform(arr)
    return {"matrix": arr.tolist(), "translation_m": t.tolist(), "quat_xyzw": q.tolist()}


def print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")


def format_pose(a_T_b: ArrayLike, label: str) -> str:
    arr = np.asarray(a_T_b, dtype=np.float64)
    t, q = pq_xyzw_from_transform(arr)
    rows = "\n".join("    [" + ", ".join(f"{v: .6f}" for v in row) + "]" for row in arr)
    return (
        f"{label}\n"
        f"  translation: x={t[0] * 1e3:.3f} mm, y={t[1] * 1e3:.3f} mm, z={t[2] * 1e3:.3f} mm\n"
        f"  quaternion (x, y, z, w): {q[0]:.6f}, {q[1]:.6f}, {q[2]:.6f}, {q[3]:.6f}\n"
        f"  matrix:\n{rows}"
    )
