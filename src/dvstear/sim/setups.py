"""Setups of the twin's patient cart: setup-joint values, ECM joints, and where the task sits.

A setup is what changes between two training sessions on a dVRK: the setup joints were moved, the
endoscope points elsewhere, the task was put down somewhere else. The shipped setups A, B and C
(``sim/data/setups.yaml``) were produced by :func:`design_setup` from a description of the view
(see ``scripts/design_setups.py``); labs can design their own the same way.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dvstear.errors import DvstearError
from dvstear.geometry.transforms import check_transform, invert
from dvstear.kinematics.cart import PatientCart
from dvstear.yamlfile import safe_load

Array = NDArray[np.float64]

SETUP_FILE = Path(__file__).resolve().parent / "data" / "setups.yaml"
SETUP_NAMES = ("A", "B", "C")
PSM_NAMES = ("PSM1", "PSM3")

__all__ = ["SETUP_NAMES", "Setup", "design_setup", "load_setup", "setup_to_dict"]


@dataclass(frozen=True)
class Setup:
    """Setup-joint values per arm (active joints, dVRK order), ECM joints, and ``cart_T_s``."""

    name: str
    description: str
    suj: dict[str, Array]
    ecm_joints: Array
    cart_T_s: Array


def setup_to_dict(setup: Setup) -> dict[str, Any]:
    rpy = Rotation.from_matrix(setup.cart_T_s[:3, :3]).as_euler("xyz", degrees=True)
    return {
        "description": setup.description,
        "suj": {k: [round(float(x), 9) for x in v] for k, v in setup.suj.items()},
        "ecm_joints": [round(float(x), 9) for x in setup.ecm_joints],
        "cart_T_s": {
            "translation": [round(float(x), 9) for x in setup.cart_T_s[:3, 3]],
            "rpy_deg": [round(float(x), 9) for x in rpy],
        },
    }


def _from_dict(name: str, data: Any, source: str) -> Setup:
    try:
        pose = np.eye(4)
        pose[:3, 3] = np.asarray(data["cart_T_s"]["translation"], dtype=np.float64)
        pose[:3, :3] = Rotation.from_euler("xyz", data["cart_T_s"]["rpy_deg"], degrees=True).as_matrix()
        return Setup(
            name=name,
            description=str(data.get("description", "")),
            suj={k: np.asarray(v, dtype=np.float64) for k, v in data["suj"].items()},
            ecm_joints=np.asarray(data["ecm_joints"], dtype=np.float64),
            cart_T_s=check_transform(pose, name="cart_T_s"),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise DvstearError(f"{source}: setup {name} is malformed ({exc})") from exc


def load_setup(name: str, path: str | os.PathLike[str] | None = None) -> Setup:
    """A setup by name from the shipped file (or another setups YAML file)."""
    file = Path(path) if path is not None else SETUP_FILE
    try:
        data = safe_load(file.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise DvstearError(f"{file}: cannot read setups ({exc})") from exc
    setups = data.get("setups", {}) if isinstance(data, dict) else {}
    if name not in setups:
        raise DvstearError(f'unknown setup "{name}" (known: {", ".join(setups)})')
    return _from_dict(name, setups[name], str(file))


def _look_at(camera_s: Array, target_s: Array, right_hint_s: Array) -> Array:
    """``s_T_c`` of an OpenCV camera at ``camera_s`` looking at ``target_s`` (image x along ``right_hint``)."""
    z = target_s - camera_s
    z /= np.linalg.norm(z)
    x = right_hint_s - (right_hint_s @ z) * z
    x /= np.linalg.norm(x)
    out = np.eye(4)
    out[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    out[:3, 3] = camera_s
    return out


def design_setup(
    name: str,
    description: str,
    cart_T_s: Array,
    view_distance_m: float,
    view_elevation_deg: float,
    view_azimuth_deg: float,
    rcm_s: dict[str, Array],
    ecm_T_lc: Array,
    cart: PatientCart | None = None,
    view_target_s: Array | None = None,
) -> Setup:
    """Solve setup-joint and ECM joint values for a described view of the task.

    The left camera is put ``view_distance_m`` from ``view_target_s`` (default: 1.5 cm above the
    task origin), seen from ``view_elevation_deg`` above the table and ``view_azimuth_deg`` to the
    side of the surgeon's direction (-y of the task); each PSM's RCM goes to ``rcm_s[name]`` (task
    frame) with its tool axis at rest pointing at the task.
    """
    cart = cart or PatientCart.si_default(PSM_NAMES)
    target = np.array([0.0, -0.004, 0.012]) if view_target_s is None else np.asarray(view_target_s, dtype=np.float64)
    el, az = np.deg2rad(view_elevation_deg), np.deg2rad(view_azimuth_deg)
    direction = np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
    s_T_lc = _look_at(target + view_distance_m * direction, target, np.array([1.0, 0.0, 0.0]))
    cart_T_ecm_goal = cart_T_s @ s_T_lc @ invert(ecm_T_lc)

    suj_ecm = cart.suj["ECM"]
    n_suj = suj_ecm.n_active
    ecm_lo, ecm_hi = cart.ecm.chain.lower, cart.ecm.chain.upper

    def ecm_residual(x: Array) -> Array:
        pose = suj_ecm.fk(x[:n_suj]) @ cart.ecm.fk(x[n_suj:])
        d_pos = (pose[:3, 3] - cart_T_ecm_goal[:3, 3]) * 100.0
        d_rot = Rotation.from_matrix(pose[:3, :3] @ cart_T_ecm_goal[:3, :3].T).as_rotvec()
        reg = 1e-3 * (x[n_suj:] - [0.0, 0.0, 0.12, 0.0])
        return np.concatenate([d_pos, d_rot, reg])

    x0 = np.concatenate([suj_ecm.simulated_position, [0.0, 0.0, 0.12, 0.0]])
    lo = np.concatenate([[0.0], -2 * np.pi * np.ones(n_suj - 1), ecm_lo + 0.05 * (ecm_hi - ecm_lo)])
    hi = np.concatenate([[0.6], 2 * np.pi * np.ones(n_suj - 1), ecm_hi - 0.05 * (ecm_hi - ecm_lo)])
    sol = least_squares(
        ecm_residual, np.clip(x0, lo, hi), bounds=(lo, hi), xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=3000
    )
    # polish without the regularisation so the view is exact
    sol = least_squares(
        lambda x: ecm_residual(x)[:6], sol.x, bounds=(lo, hi), xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=3000
    )
    if np.linalg.norm(sol.fun[:6]) > 1e-4:
        raise DvstearError(
            f"setup {name}: the ECM cannot reach the requested view (residual {np.linalg.norm(sol.fun[:6]):.3g})"
        )
    suj = {"ECM": sol.x[:n_suj]}
    for psm in PSM_NAMES:
        arm = cart.suj[psm]
        rcm_cart = (cart_T_s @ np.r_[rcm_s[psm], 1.0])[:3]
        axis_goal = rcm_cart - (cart_T_s @ np.r_[0.0, 0.0, 0.015, 1.0])[:3]
        axis_goal /= np.linalg.norm(axis_goal)

        def psm_residual(x: Array, arm: Any = arm, rcm_cart: Array = rcm_cart, axis_goal: Array = axis_goal) -> Array:
            pose = arm.fk(x)
            return np.concatenate([(pose[:3, 3] - rcm_cart) * 100.0, 0.3 * (pose[:3, 2] - axis_goal)])

        best = None
        sp = np.asarray(arm.simulated_position, dtype=np.float64)
        for start in (sp, sp + 0.5, sp - 0.5):
            n = arm.n_active
            lo_p = np.concatenate([[0.0], -2 * np.pi * np.ones(n - 1)])
            hi_p = np.concatenate([[0.6], 2 * np.pi * np.ones(n - 1)])
            s = least_squares(
                psm_residual, np.clip(start, lo_p, hi_p), bounds=(lo_p, hi_p), xtol=1e-14, ftol=1e-14, max_nfev=3000
            )
            if best is None or s.cost < best.cost:
                best = s
        assert best is not None
        # keep the best orientation found, then make the RCM position exact
        best = least_squares(
            lambda x, r=psm_residual: r(x)[:3],
            best.x,
            bounds=(lo_p, hi_p),
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
            max_nfev=3000,
        )
        if np.linalg.norm(best.fun[:3]) > 1e-4:
            raise DvstearError(f"setup {name}: the setup joints of {psm} cannot put its RCM at {rcm_s[psm]}")
        suj[psm] = best.x
    return Setup(name, description, suj, sol.x[n_suj:], cart_T_s)
