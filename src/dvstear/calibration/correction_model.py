"""The API correction's models, named in one place.

Every model is the camera-side ``c_T_ck`` of the paper (``p_c = c_T_ck @ p_ck``, the reported tool
seen through the hand-eye moved onto the true one); a **joint-dependent** model adds a correction of
the reported joints (:class:`~dvstear.kinematics.correction.JointCorrection`) fitted with it. The
rig stores each joint-dependent model under its name beside the rigid ``c_T_ck``
(:meth:`dvstear.calibration.rig.Rig.save_api_correction`), the fit and the choice between the
models are :func:`dvstear.calibration.kinematic_correction.fit_corrections` and
:func:`~dvstear.calibration.kinematic_correction.chosen_model`; the command line offers
:data:`CORRECTION_MODELS`. A new model is a member here and its fit there.
"""

from __future__ import annotations

from enum import StrEnum

from dvstear.errors import DvstearError

__all__ = ["CORRECTION_MODELS", "CorrectionModel"]


class CorrectionModel(StrEnum):
    """Which API correction: equal to its name as a string (``CorrectionModel.POSE == "pose"``), so
    rig files, recordings and command lines keep plain names."""

    RIGID = "rigid"
    POSE = "pose"

    @property
    def joint_dependent(self) -> bool:
        """Whether the model corrects the reported joints as well (stored with a ``joint`` part)."""
        return self is not CorrectionModel.RIGID

    @property
    def description(self) -> str:
        """How a message names it."""
        return _DESCRIPTIONS[self]

    @classmethod
    def parse(cls, value: object, where: str = "") -> CorrectionModel:
        """``value`` as a model; anything else is a :class:`DvstearError` naming the known ones."""
        try:
            return cls(str(value))
        except ValueError:
            known = ", ".join(m.value for m in cls)
            raise DvstearError(f"{where}unknown correction model {value!r} (known: {known})") from None


_DESCRIPTIONS = {
    CorrectionModel.RIGID: "the rigid correction (the paper's c_T_ck)",
    CorrectionModel.POSE: "the pose-dependent correction (c_T_ck and a joint correction)",
}

#: the names, for a command line's choices
CORRECTION_MODELS = tuple(m.value for m in CorrectionModel)
