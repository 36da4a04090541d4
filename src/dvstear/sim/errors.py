"""The twin's error model: how the reported kinematics differ from the truth, like a real dVRK.

Parameters (all in :class:`ErrorModel`, metres and radians):

1. **Setup-joint potentiometer offsets** (``suj_*``): every active setup joint of every arm reads a
   fixed offset, drawn once per setup and seed (revolute ``suj_revolute_std_rad``, prismatic
   ``suj_prismatic_std_m``). They are redrawn until the reported ECM-to-PSM position error of every
   PSM at the setup's nominal pose is inside ``suj_error_range_m`` (default 10 to 50 mm, what dVRK
   users see). This is the error the API correction removes; it is constant for a setup.
2. **Instrument compliance** (``compliance_per_m``): the shaft sags under gravity. The true tip is
   displaced by ``compliance_per_m * L**2`` along gravity perpendicular to the shaft (L: shaft
   length beyond the RCM, metres) and tilted by ``1.5 * deflection / L`` (a cantilever with an end
   load): about 0.5 to 1.5 mm over the tasks' workspace (shaft 0.1 to 0.2 m beyond the RCM), varying
   with the pose. Not in the reported pose.
3. **Cable stretch** (``cable_gain``, ``cable_bias_rad``): the reported wrist pitch and yaw are
   ``true * (1 + gain) + bias``; with the 9.1 mm wrist this is a fraction of a millimetre and about
   1 to 2 degrees at the tool frame.
4. **Joint noise** (``joint_noise_rad``, ``joint_noise_m``, ``jaw_noise_rad``): white noise on every
   reported joint and the jaw, every sample.
5. **Latency** (``latency_ns``): the reported sample stamped ``t`` shows the robot at ``t - latency``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]

__all__ = ["ErrorModel", "compliance_transform"]


@dataclass(frozen=True)
class ErrorModel:
    suj_revolute_std_rad: float = 0.012
    suj_prismatic_std_m: float = 0.004
    suj_error_range_m: tuple[float, float] = (0.010, 0.050)
    compliance_per_m: float = 0.05
    cable_gain: float = 0.03
    cable_bias_rad: float = 0.012
    joint_noise_rad: float = 1e-4
    joint_noise_m: float = 2e-5
    jaw_noise_rad: float = 1e-3
    latency_ns: int = 0

    @classmethod
    def perfect(cls) -> ErrorModel:
        """No error at all: reported equals true (for tests of the pipeline's algebra)."""
        return cls(0.0, 0.0, (0.0, np.inf), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)


def compliance_transform(
    rcm_T_psm: Array, shaft_dir_rcm: Array, gravity_rcm: Array, shaft_length_m: float, k: float
) -> Array:
    """True tool pose in the RCM frame given the rigid-model pose: sag along gravity, tilt at the tip."""
    if k == 0.0 or shaft_length_m <= 0.0:
        return rcm_T_psm
    g = gravity_rcm - (gravity_rcm @ shaft_dir_rcm) * shaft_dir_rcm
    norm = float(np.linalg.norm(g))
    if norm < 1e-9:
        return rcm_T_psm
    g /= norm
    deflection = k * shaft_length_m**2
    tilt = 1.5 * deflection / shaft_length_m
    axis = np.cross(shaft_dir_rcm, g)
    out = rcm_T_psm.copy()
    turn = Rotation.from_rotvec(tilt * axis / max(float(np.linalg.norm(axis)), 1e-12)).as_matrix()
    out[:3, :3] = turn @ rcm_T_psm[:3, :3]
    out[:3, 3] = rcm_T_psm[:3, 3] + deflection * g
    return out
