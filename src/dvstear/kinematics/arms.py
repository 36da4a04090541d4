"""Kinematic models of the dVRK arms: PSM with its instrument, ECM with its endoscope, setup joints.

These hold numbers only; :mod:`dvstear.kinematics.config` builds them from the dVRK's files. The
composition of setup joints and arms the way the console does it is in
:mod:`dvstear.kinematics.cart`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.errors import KinematicsError
from dvstear.kinematics.dh import DHChain, DHLink

Array = NDArray[np.float64]

__all__ = ["ECMKinematics", "PSMKinematics", "SUJArm", "SUJKinematics", "ToolDescription"]

#: dVRK endoscope types (``mtsIntuitiveResearchKitEndoscopeTypes``) and the tilt of their tip
#: about x (rad): UP scopes look -30 degrees, DOWN scopes +30 degrees.
ENDOSCOPE_TILT_RAD: dict[str, float] = {
    f"{family}_{view}": tilt
    for family in ("Classic_SD", "Classic_HD", "Si_HD", "Custom")
    for view, tilt in (("STRAIGHT", 0.0), ("UP", -np.pi / 6.0), ("DOWN", np.pi / 6.0))
}


def endoscope_tip_offset(endoscope: str) -> Array:
    """``rcm_chain_tip_T_ecm``: the console's tool-tip offset for an endoscope type.

    As in ``mtsIntuitiveResearchKitECM::set_endoscope_type``: a fixed rotation (and 0.18 m along z
    for custom scopes), then the 30-degree tilt about x for UP/DOWN scopes.
    """
    if endoscope not in ENDOSCOPE_TILT_RAD:
        known = ", ".join(sorted(ENDOSCOPE_TILT_RAD))
        raise KinematicsError(f'unknown endoscope type "{endoscope}" (known: {known})')
    base = np.array([[0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    if endoscope.startswith("Custom"):
        base[2, 3] = 0.18
    tilt = ENDOSCOPE_TILT_RAD[endoscope]
    c, s = np.cos(tilt), np.sin(tilt)
    rot_x = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, c, -s, 0.0], [0.0, s, c, 0.0], [0.0, 0.0, 0.0, 1.0]])
    return base @ rot_x


@dataclass(frozen=True)
class ToolDescription:
    """An instrument as its dVRK tool file describes it.

    ``key`` is the arm file's spelling (``"LARGE_NEEDLE_DRIVER:420006[1]"``), ``links`` the joints the
    tool adds to the arm (roll, wrist pitch, wrist yaw), ``tooltip_offset`` the constant
    ``last_link_T_tool`` (a pure rotation for the Large Needle Driver), ``jaw_limits`` radians.
    """

    key: str
    name: str
    model: str
    version: int | None
    description: str
    generation: str
    source: str
    links: tuple[DHLink, ...]
    tooltip_offset: Array
    jaw_limits: tuple[float, float] | None


@dataclass(frozen=True)
class PSMKinematics:
    """A PSM with its instrument: ``rcm_T_tool = DH(q) @ tooltip_offset`` (``local/measured_cp``)."""

    name: str
    generation: str
    source: str
    chain: DHChain
    tool: ToolDescription

    @property
    def joint_names(self) -> list[str]:
        return self.chain.joint_names

    @property
    def n_joints(self) -> int:
        return len(self.chain)

    @property
    def tooltip_offset(self) -> Array:
        return self.tool.tooltip_offset

    def fk(self, q: ArrayLike) -> Array:
        """``rcm_T_psm`` (the tool frame in the arm's RCM frame) for joints ``q`` (6,) or (N, 6)."""
        return self.chain.fk(q) @ self.tool.tooltip_offset

    def ik(self, rcm_T_psm: ArrayLike, q_ref: ArrayLike | None = None) -> Array:
        """Closed-form inverse kinematics; see :func:`dvstear.kinematics.ik.psm_ik`."""
        from dvstear.kinematics.ik import psm_ik

        return psm_ik(self, rcm_T_psm, q_ref=q_ref)


@dataclass(frozen=True)
class ECMKinematics:
    """The ECM: ``rcm_T_ecm = DH(q) @ endoscope_tip_offset`` (``/ECM/local/measured_cp``)."""

    name: str
    generation: str
    source: str
    chain: DHChain
    endoscope: str
    mounting_pitch: float | None
    tip_offset: Array = field(repr=False)

    @property
    def joint_names(self) -> list[str]:
        return self.chain.joint_names

    @property
    def n_joints(self) -> int:
        return len(self.chain)

    def fk(self, q: ArrayLike) -> Array:
        """``rcm_T_ecm`` (the endoscope tip in the ECM's RCM frame) for joints ``q`` (4,) or (N, 4)."""
        return self.chain.fk(q) @ self.tip_offset


@dataclass(frozen=True)
class SUJArm:
    """Setup joints of one arm: ``cart_T_base = world_origin_to_SUJ @ DH(q) @ SUJ_tip_to_tool_origin``.

    ``base`` is the arm's RCM (its first DH frame). Passive joints (Si) take the value 0 (their
    fixed angle is in the DH ``theta``); only the active joints are inputs. A *fixed* SUJ (the dVRK's
    ``suj-fixed`` files) has no joints and a constant ``cart_T_base``.
    """

    name: str
    chain: DHChain
    world_to_suj: Array = field(repr=False)
    suj_tip_to_base: Array = field(repr=False)
    simulated_position: Array | None = field(default=None, repr=False)
    fixed_cart_T_base: Array | None = field(default=None, repr=False)

    @property
    def n_active(self) -> int:
        return sum(1 for lk in self.chain.links if lk.mode != "passive")

    @property
    def joint_names(self) -> list[str]:
        """The dVRK's names of the active setup joints, ``SUJ_<arm>_J0`` ..."""
        return [f"SUJ_{self.name}_J{i}" for i in range(self.n_active)]

    def fk(self, q_active: ArrayLike | None = None) -> Array:
        """``cart_T_base`` of this arm (its RCM frame in the cart frame)."""
        if self.fixed_cart_T_base is not None:
            return self.fixed_cart_T_base.copy()
        if q_active is None:
            if self.simulated_position is None:
                raise KinematicsError(f"SUJ {self.name}: no joint values given and none simulated in the file")
            q_active = self.simulated_position
        qa = np.asarray(q_active, dtype=np.float64)
        n = self.n_active
        if qa.shape[-1:] != (n,):
            raise KinematicsError(f"SUJ {self.name}: expected {n} active joint values, got shape {qa.shape}")
        # As the console does: the active values fill the active joints, passive joints are 0.
        active = np.array([lk.mode != "passive" for lk in self.chain.links])
        full = np.zeros((*qa.shape[:-1], len(self.chain)))
        full[..., active] = qa
        return self.world_to_suj @ self.chain.fk(full) @ self.suj_tip_to_base


@dataclass(frozen=True)
class SUJKinematics:
    """All setup-joint arms of a patient cart (``ECM``, ``PSM1``, ``PSM2``, ``PSM3``)."""

    source: str
    generation: str
    arms: dict[str, SUJArm]

    def __getitem__(self, name: str) -> SUJArm:
        try:
            return self.arms[name]
        except KeyError:
            raise KinematicsError(
                f'{self.source}: no setup joints for arm "{name}" (has {", ".join(self.arms)})'
            ) from None
