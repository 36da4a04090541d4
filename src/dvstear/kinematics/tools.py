"""Instrument geometry for the ghost tools: wrist axes, pitch-to-yaw distance, jaw pivot and tips.

Frames (all follow the instrument's DH parameters, so they agree with the robot's own FK):

- ``psm``: the tool frame as ``/PSMx/measured_cp`` reports it. For the Large Needle Driver it sits
  on the wrist-yaw axis (the jaw pivot), z along the jaws, and the yaw axis is ``-x``.
- ``w``: the wrist centre. dvstear's convention: ``w`` is the jaw pivot with the orientation of
  ``psm``, so ``psm_T_w`` is the identity for tools whose ``measured_cp`` is at the pivot, and a
  pure translation for tools whose control point is elsewhere (``ToolDimensions.pivot_to_control_m``).
- ``body``: the clevis between the pitch and yaw axes, the last-but-one DH frame (origin on the
  pitch axis); ``body_T_w(q_wrist_yaw)`` is the wrist-yaw DH link followed by the tool-tip offset.
- ``shaft``: the DH frame after the roll joint (origin on the pitch axis, z along the shaft towards
  the tip); ``shaft_T_body(q_wrist_pitch)`` is the wrist-pitch DH link.
- ``jl``, ``jr``: the jaws, rotated about the yaw axis through the pivot by +jaw/2 and -jaw/2.

Per-tool dimensions that the DH parameters do not carry (shaft diameter, jaw length...) come from
the named table :data:`TOOL_DIMENSIONS`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dvstear.errors import KinematicsError
from dvstear.geometry.transforms import invert, translation_transform
from dvstear.kinematics.arms import PSMKinematics
from dvstear.kinematics.dh import DHLink

Array = NDArray[np.float64]

__all__ = ["TOOL_DIMENSIONS", "InstrumentGeometry", "ToolDimensions", "instrument_geometry", "jaw_tip_psm"]


@dataclass(frozen=True)
class ToolDimensions:
    """Dimensions of an instrument that are not in its DH parameters (metres).

    ``jaw_length_m`` is pivot to jaw tip (dvrk_model's ``tool_tip`` offset);
    ``pivot_to_control_m`` is where ``measured_cp`` sits along the tool z axis relative to the jaw
    pivot (0 for the Large Needle Driver, whose ``measured_cp`` is on the yaw axis).
    """

    shaft_diameter_m: float
    shaft_length_m: float
    body_diameter_m: float
    jaw_length_m: float
    jaw_width_m: float
    jaw_thickness_m: float
    pivot_to_control_m: float = 0.0


#: Named table of instrument dimensions, keyed by the dVRK tool name then model.
TOOL_DIMENSIONS: dict[str, ToolDimensions] = {
    # Large Needle Driver, 8 mm instrument: jaw tips 10.2 mm past the yaw axis (dvrk_model,
    # instrument family 006). Shaft length is the visible part rendered behind the wrist.
    "LARGE_NEEDLE_DRIVER:400006": ToolDimensions(
        shaft_diameter_m=0.0083,
        shaft_length_m=0.40,
        body_diameter_m=0.0080,
        jaw_length_m=0.0102,
        jaw_width_m=0.0030,
        jaw_thickness_m=0.0015,
    ),
    "LARGE_NEEDLE_DRIVER:420006": ToolDimensions(
        shaft_diameter_m=0.0083,
        shaft_length_m=0.45,
        body_diameter_m=0.0080,
        jaw_length_m=0.0102,
        jaw_width_m=0.0030,
        jaw_thickness_m=0.0015,
    ),
}


def _dimensions(name: str, model: str) -> ToolDimensions:
    key = f"{name}:{model}"
    if key not in TOOL_DIMENSIONS:
        raise KinematicsError(
            f"no instrument dimensions for {key}; add an entry to dvstear.kinematics.tools.TOOL_DIMENSIONS"
        )
    return TOOL_DIMENSIONS[key]


@dataclass(frozen=True)
class InstrumentGeometry:
    """Geometry of a wristed instrument, from its tool file plus :data:`TOOL_DIMENSIONS`."""

    tool_key: str
    wrist_pitch: DHLink
    wrist_yaw: DHLink
    tooltip_offset: Array
    dimensions: ToolDimensions

    @property
    def pitch_to_yaw_m(self) -> float:
        """Distance between the wrist-pitch and wrist-yaw axes (9.1 mm for the Large Needle Driver)."""
        return float(np.hypot(self.wrist_yaw.a, self.wrist_yaw.d))

    @property
    def yaw_axis_psm(self) -> Array:
        """Unit vector of the wrist-yaw (and jaw) axis in the ``psm`` frame."""
        return invert(self.tooltip_offset)[:3, :3] @ np.array([0.0, 0.0, 1.0])

    @property
    def psm_T_w(self) -> Array:
        """From the wrist centre (jaw pivot) to the reported tool frame: a pure translation."""
        return translation_transform([0.0, 0.0, -self.dimensions.pivot_to_control_m])

    @property
    def jaw_pivot_psm(self) -> Array:
        return self.psm_T_w[:3, 3].copy()

    @property
    def jaw_tip_psm(self) -> Array:
        """Jaw tip (closed jaws) in the reported tool frame ``psm`` (metres): the point that touches."""
        return (self.psm_T_w @ np.append(self.jaw_tip_w, 1.0))[:3]

    @property
    def jaw_tip_w(self) -> Array:
        """Jaw tip (closed jaws) in the ``w`` frame."""
        return np.array([0.0, 0.0, self.dimensions.jaw_length_m])

    def shaft_T_body(self, q_wrist_pitch: float) -> Array:
        """Wrist-pitch DH link: maps points of the clevis (body) into the shaft frame."""
        return self.wrist_pitch.transform(q_wrist_pitch)

    def body_T_w(self, q_wrist_yaw: float) -> Array:
        """Wrist-yaw DH link then the tool-tip offset: maps points of ``w`` into the body frame."""
        return self.wrist_yaw.transform(q_wrist_yaw) @ self.tooltip_offset

    def w_T_jaw(self, angle: float) -> Array:
        """A jaw rotated by ``angle`` (rad) about the yaw axis through the pivot (+jaw/2 left, -jaw/2 right)."""
        out = np.eye(4)
        out[:3, :3] = Rotation.from_rotvec(angle * self.yaw_axis_psm).as_matrix()
        return out

    def part_poses(self, psm_pose: Array, q_wrist_pitch: float, q_wrist_yaw: float, jaw: float) -> dict[str, Array]:
        """``x_T_part`` for the four rigid parts, walking backwards from ``x_T_psm`` (paper eq. 2).

        ``psm_pose`` is the tool pose in any frame ``x`` (``s_T_psm`` for the ghost renderer).
        """
        x_T_w = psm_pose @ self.psm_T_w
        x_T_body = x_T_w @ invert(self.body_T_w(q_wrist_yaw))
        return {
            "jaw_left": x_T_w @ self.w_T_jaw(+0.5 * jaw),
            "jaw_right": x_T_w @ self.w_T_jaw(-0.5 * jaw),
            "body": x_T_body,
            "shaft": x_T_body @ invert(self.shaft_T_body(q_wrist_pitch)),
        }


def instrument_geometry(psm: PSMKinematics) -> InstrumentGeometry:
    """The ghost-tool geometry of the instrument mounted on ``psm``."""
    names = psm.joint_names
    try:
        pitch = psm.chain.links[names.index("wrist_pitch")]
        yaw = psm.chain.links[names.index("wrist_yaw")]
    except ValueError:
        raise KinematicsError(f"{psm.tool.source}: instrument has no wrist_pitch/wrist_yaw joints") from None
    return InstrumentGeometry(
        tool_key=f"{psm.tool.name}:{psm.tool.model}",
        wrist_pitch=pitch,
        wrist_yaw=yaw,
        tooltip_offset=psm.tooltip_offset,
        dimensions=_dimensions(psm.tool.name, psm.tool.model),
    )


def psm_for_tool(tool_key: str) -> PSMKinematics:
    """The PSM kinematics for an instrument's tool key (Si tools have 6-digit numbers from 420000 up)."""
    from dvstear.kinematics.config import load_psm

    digits = "".join(ch for ch in tool_key.split(":")[-1] if ch.isdigit())[:6]
    return load_psm("psm-si" if digits.startswith("42") else "psm-classic", tool=tool_key)


def jaw_tip_psm(tool_key: str, arm: str = "psm-si") -> Array:
    """The jaw tip of the instrument ``tool_key`` (``LARGE_NEEDLE_DRIVER:420006[1]``) in its tool frame.

    The instrument's own geometry (its tool file and :data:`TOOL_DIMENSIONS`), never a constant:
    different tools put the control point at different places.
    """
    from dvstear.kinematics.config import load_psm

    return instrument_geometry(load_psm(arm, tool=tool_key)).jaw_tip_psm
