"""dVRK kinematics: configuration files, modified DH, PSM/ECM/SUJ, instrument geometry, PSM IK.

numpy/scipy only; no ROS, rendering or I/O beyond reading the configuration files.
"""

from dvstear.kinematics.arms import ECMKinematics, PSMKinematics, SUJArm, SUJKinematics, ToolDescription
from dvstear.kinematics.cart import PatientCart
from dvstear.kinematics.config import (
    ARM_ALIASES,
    PACKAGED_SHARE,
    find_arm_file,
    load_arm,
    load_ecm,
    load_psm,
    load_suj,
    packaged_arm_names,
)
from dvstear.kinematics.dh import DHChain, DHLink
from dvstear.kinematics.ik import psm_ik, psm_ik_all
from dvstear.kinematics.tools import TOOL_DIMENSIONS, InstrumentGeometry, ToolDimensions, instrument_geometry

__all__ = [
    "ARM_ALIASES",
    "PACKAGED_SHARE",
    "TOOL_DIMENSIONS",
    "DHChain",
    "DHLink",
    "ECMKinematics",
    "InstrumentGeometry",
    "PSMKinematics",
    "PatientCart",
    "SUJArm",
    "SUJKinematics",
    "ToolDescription",
    "ToolDimensions",
    "find_arm_file",
    "instrument_geometry",
    "load_arm",
    "load_ecm",
    "load_psm",
    "load_suj",
    "packaged_arm_names",
    "psm_ik",
    "psm_ik_all",
]
