"""The patient cart: setup joints, ECM and PSMs composed the way the dVRK console composes them.

This is the one place where the console's chains are written (``mtsIntuitiveResearchKitSUJSi``):

- ``cart_T_ecmrcm = SUJ_ECM(q)``; ``cart_T_ecm = cart_T_ecmrcm @ ECM(q)`` is ``/ECM/measured_cp``.
- ``cart_T_psmrcm = SUJ_PSMx(q)``; the console gives each PSM the base frame
  ``ecm_T_psmrcm = inv(cart_T_ecm) @ cart_T_psmrcm`` (``/SUJ/PSMx/measured_cp``), so
  ``ecm_T_psm = ecm_T_psmrcm @ PSM(q)`` is ``/PSMx/measured_cp``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.errors import KinematicsError
from dvstear.geometry.transforms import invert
from dvstear.kinematics.arms import ECMKinematics, PSMKinematics, SUJKinematics
from dvstear.kinematics.config import load_ecm, load_psm, load_suj

Array = NDArray[np.float64]

__all__ = ["PatientCart"]


@dataclass(frozen=True)
class PatientCart:
    """Setup joints, ECM and PSMs of one patient cart."""

    suj: SUJKinematics
    ecm: ECMKinematics
    psms: dict[str, PSMKinematics] = field(default_factory=dict)

    @classmethod
    def si_default(cls, psm_names: tuple[str, ...] = ("PSM1", "PSM3")) -> PatientCart:
        """The packaged Si cart: Si setup joints, Si ECM (straight HD scope), Large Needle Drivers."""
        return cls(
            suj=load_suj("suj-si"),
            ecm=load_ecm("ecm-si"),
            psms={name: load_psm("psm-si", name=name) for name in psm_names},
        )

    @classmethod
    def classic_default(cls, psm_names: tuple[str, ...] = ("PSM1", "PSM3")) -> PatientCart:
        """The packaged Classic cart with Large Needle Drivers 400006."""
        return cls(
            suj=load_suj("suj-classic"),
            ecm=load_ecm("ecm-classic"),
            psms={name: load_psm("psm-classic", name=name) for name in psm_names},
        )

    def psm(self, name: str) -> PSMKinematics:
        try:
            return self.psms[name]
        except KeyError:
            raise KinematicsError(f"no arm {name} on this cart (has {', '.join(self.psms)})") from None

    def cart_T_ecm(self, q_ecm: ArrayLike, q_suj_ecm: ArrayLike | None = None) -> Array:
        """``/ECM/measured_cp``: the endoscope tip in the cart frame."""
        return self.suj["ECM"].fk(q_suj_ecm) @ self.ecm.fk(q_ecm)

    def cart_T_psmrcm(self, name: str, q_suj_psm: ArrayLike | None = None) -> Array:
        """The RCM (base) frame of a PSM in the cart frame (``/SUJ/PSMx/local/measured_cp``)."""
        return self.suj[name].fk(q_suj_psm)

    def ecm_T_psmrcm(
        self, name: str, q_ecm: ArrayLike, q_suj_ecm: ArrayLike | None = None, q_suj_psm: ArrayLike | None = None
    ) -> Array:
        """The base frame the console gives a PSM (``/SUJ/PSMx/measured_cp``)."""
        return invert(self.cart_T_ecm(q_ecm, q_suj_ecm)) @ self.cart_T_psmrcm(name, q_suj_psm)

    def ecm_T_psm(
        self,
        name: str,
        q_psm: ArrayLike,
        q_ecm: ArrayLike,
        q_suj_ecm: ArrayLike | None = None,
        q_suj_psm: ArrayLike | None = None,
    ) -> Array:
        """``/PSMx/measured_cp``: the PSM tool frame in the ECM tip frame."""
        return self.ecm_T_psmrcm(name, q_ecm, q_suj_ecm, q_suj_psm) @ self.psm(name).fk(q_psm)
