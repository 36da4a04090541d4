"""The twin's error physics: how one physical dVRK differs from what its configuration files say.

This module is the twin's measuring instrument for accuracy, written from the robot's mechanics
and from published dVRK figures (``shared/reference/dvrk-errors.md``), independently of every
calibration or correction method in the project. A drawn robot is a set of physical parameters
(as-built link geometry, sensor offsets, transmission ratios, cable and belt stiffnesses,
friction, instrument tolerances) drawn from :class:`Magnitudes`; no drawn robot is fitted or
rescaled to a target figure. The magnitudes come from the mechanism and citations and were then
checked with :func:`tracker_protocol_residual`, the optical-tracker measurement of dvrk-errors.md.

What the mechanism does, and where each effect lives
----------------------------------------------------
``ArmPhysics.true_pose(q_link, gravity, load)``: where the control point really is for the TRUE
link positions (the angles/positions at the joints' output). History-free. It contains

- **geometry**: machining/assembly errors on every modified-DH parameter (alpha, a, theta, d) of
  the arm's links, and of the instrument mount (the sterile adapter: alpha, a of the roll link);
- **rcm**: the pitch is a belt-driven double parallelogram (as on the da Vinci): an input crank
  (link 1, pivot O1 on the yaw link, parallel to the shaft), a link that should keep its
  orientation (link 2, along the yaw axis), and the shaft carrier (link 3, hinged at J3 on the
  shaft line). Belt/pulley ratio errors ``e1, e2`` make link 2 turn by ``e1*phi`` and the shaft by
  ``(e1 + e2)*phi`` more than the input; link-length and hinge errors move the shaft line. The
  pivot (where the shaft crosses the nominal RCM) therefore moves with the pitch angle;
- **compliance**: the same belts stretch under the gravity moments they carry (so the pivot also
  moves with the arm's orientation against gravity and with the load); the yaw link and its
  bearing bend about the two axes perpendicular to the yaw axis (the yaw cable carries only the
  moment about its own axis; the rest, the pitch drive's reaction included, goes through the yaw
  link): a rotation about the yaw-bearing point, which also moves the RCM; the instrument shaft
  (or endoscope) bends as a beam clamped in the carriage and propped by the cannula at the RCM,
  under the tip mass plus the held load;
- **instrument** (PSM: changed by :meth:`RobotPhysics.with_instrument`; ECM: the endoscope):
  shaft length, wrist DH tolerances, shaft straightness (a constant bend that turns with roll),
  the jaw length, the jaw tips' lateral offset and direction.

``ArmPhysics.reported_joints(t, q_link, gravity, load, jaw)``: the joint values the console
computes from the motor encoders through the NOMINAL ratios and coupling. It contains

- **joint_offsets**: encoder/potentiometer offsets after homing (yaw/pitch, insertion, arm-side
  wrist actuators, and the instrument's input-disk engagement offsets);
- **gear_ratio**: capstan/gear ratio errors (the reported value is scaled);
- **wrist_coupling**: the instrument's actuator-to-joint coupling as built differs from the
  configured one (each non-zero entry of ``ActuatorToJointPosition``);
- **cable_stretch**: the motor leads the link by the transmission compliance times the torque it
  must supply: gravity (from a point-mass model, by virtual work), the inertial torque of the
  trajectory, the load at the tip, and the jaw grip torque; wrist torques are mapped to the
  actuators through the as-built coupling (``tau_act = C^T tau_joint``), so a grip moves the
  reported wrist yaw when the two jaw cables differ in stiffness;
- **hysteresis**: friction in each transmission with memory, a Dahl (1968) friction state per
  actuator driven by that actuator's displacement (rate-independent, smooth, closed loops; not a
  dead band); the motor leads the link by (friction torque) x (transmission compliance).

``draw_setup_joint_errors``: per-session setup-joint potentiometer offsets (**setup_joints**).

Frames and units: metres, radians, kilograms, newtons. ``gravity_base`` is the unit direction of
gravity in the arm's NOMINAL base (RCM) frame, the frame of ``PSMKinematics.fk`` /
``ECMKinematics.fk``; for the Si cart it is ``cart_T_base[:3, :3].T @ (0, 0, -1)`` (the cart's z is
up; only the passive setup joints tilt the arms, so it is constant per arm and
:attr:`ArmPhysics.gravity_base_default` gives it for the packaged setup).
"""

from __future__ import annotations

import itertools
import math
import zlib
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dvstear.errors import DvstearError
from dvstear.kinematics import config as _config
from dvstear.kinematics.arms import ECMKinematics, PSMKinematics
from dvstear.kinematics.cart import PatientCart
from dvstear.kinematics.dh import DHLink
from dvstear.kinematics.tools import instrument_geometry

Array = NDArray[np.float64]

__all__ = [
    "PROFILES",
    "SOURCES",
    "ArmPhysics",
    "Magnitudes",
    "PhysicsError",
    "RobotPhysics",
    "draw_robot",
    "draw_setup_joint_errors",
    "tracker_protocol_poses",
    "tracker_protocol_residual",
]

#: Standard gravity (m/s^2).
G = 9.80665
_DEG = math.pi / 180.0


class PhysicsError(DvstearError, ValueError):
    """A request to the error physics is malformed (unknown profile, bad shapes, bad gravity)."""


# ---------------------------------------------------------------------------------------------
# Magnitudes
# ---------------------------------------------------------------------------------------------

_ERR = "dvrk-errors.md"


def _m(value: Any, source: str, unit: str, cite: str) -> Any:
    return field(default=value, metadata={"source": source, "unit": unit, "cite": cite})


@dataclass(frozen=True)
class Magnitudes:
    """Every magnitude of every error source (SI units; 1-sigma of a normal draw unless noted).

    Each field's ``metadata`` holds its source, unit and citation (``describe()`` returns them);
    the comment above each field gives the reasoning. ``UNVERIFIED`` = no primary dVRK figure.
    Compliances and friction half-widths are the nominal values of every robot; each robot's
    transmissions and belts then differ by fixed log-normal spreads (20 % stiffness, 25 % friction),
    which are shapes of the population, not magnitudes (zeroing a magnitude zeroes its effect).
    """

    name: str = "realistic"

    # --- geometry: machining / assembly of the arm (per robot) -----------------------------------
    # Link lengths a, d of the arm's DH links: 0.1 mm, a machined-and-assembled aluminium
    # linkage; industrial-arm calibrations identify deviations of 0.1-1 mm. UNVERIFIED for dVRK.
    psm_dh_length_m: float = _m(
        1.0e-4, "geometry", "m", "UNVERIFIED (machining tolerance; kinematic-calibration literature)"
    )
    # Twists alpha and joint offsets theta: 0.05 deg (axis perpendicularity of bored bearing seats).
    psm_dh_angle_rad: float = _m(0.05 * _DEG, "geometry", "rad", "UNVERIFIED (assembly tolerance)")
    ecm_dh_length_m: float = _m(1.0e-4, "geometry", "m", "UNVERIFIED (as PSM)")
    ecm_dh_angle_rad: float = _m(0.05 * _DEG, "geometry", "rad", "UNVERIFIED (as PSM)")

    # --- joint_offsets: encoder / potentiometer offsets after homing ----------------------------
    # PSM yaw/pitch: "not quantified" (pots-depth.rst); bounded by the Si pot-encoder trip of 1 deg.
    psm_offset_yaw_pitch_rad: float = _m(
        0.1 * _DEG, "joint_offsets", "rad", f"{_ERR}: joints 1-2 'not quantified'; Si consistency limit 1 deg"
    )
    # Insertion: "often 5-10 mm" uncalibrated; the pots-depth procedure "converges to +/-0.1-0.2
    # mm" (calibrated PSM: RMSE 1.86 mm): a lab that ran it, limited by the procedure's own
    # errors (the other sources below): sigma 1.5 mm.
    psm_offset_insertion_m: float = _m(
        1.5e-3, "joint_offsets", "m", f"{_ERR}: pots-depth.rst (uncalibrated 5-10 mm; calibrated RMSE 1.86 mm)"
    )
    # Wrist actuators 4-7 (arm-side pots): first-pass corrections -1.48, -0.82, -0.35, +0.07 deg
    # (RMS 0.86 deg), second pass <= 0.06 deg: sigma 0.5 deg.
    psm_offset_wrist_actuator_rad: float = _m(
        0.5 * _DEG, "joint_offsets", "rad", f"{_ERR}: potentiometers.rst example output"
    )
    # The instrument's input disks engage the sterile adapter within a tolerance (per instrument).
    psm_offset_engagement_rad: float = _m(
        0.3 * _DEG, "joint_offsets", "rad", "UNVERIFIED (input-disk engagement tolerance)"
    )
    ecm_offset_yaw_pitch_rad: float = _m(
        0.15 * _DEG, "joint_offsets", "rad", "UNVERIFIED (ECM: same pot mechanism as the PSM)"
    )
    # ECM insertion: "no physical marker" for its zero, set by eye.
    ecm_offset_insertion_m: float = _m(
        5.0e-3, "joint_offsets", "m", f"{_ERR}: ECM row (sawIntuitiveResearchKit PR #77); value UNVERIFIED"
    )
    ecm_offset_roll_rad: float = _m(0.5 * _DEG, "joint_offsets", "rad", "UNVERIFIED")

    # --- gear_ratio: capstan / gear ratio errors (relative) ------------------------------------
    # A capstan's effective radius is the drum radius plus half the cable diameter: 0.05 mm on
    # a 15-50 mm drum is 0.1-0.3 %.
    psm_ratio_yaw_pitch_rel: float = _m(3.0e-3, "gear_ratio", "1", "UNVERIFIED (capstan effective radius)")
    # Insertion-axis scale error: UNVERIFIED in dvrk-errors.md ("the docs cover only the offset").
    psm_ratio_insertion_rel: float = _m(5.0e-3, "gear_ratio", "1", f"UNVERIFIED ({_ERR}: insertion scale error)")
    psm_ratio_wrist_rel: float = _m(3.0e-3, "gear_ratio", "1", "UNVERIFIED")
    ecm_ratio_rel: float = _m(3.0e-3, "gear_ratio", "1", "UNVERIFIED (as PSM)")
    ecm_ratio_insertion_rel: float = _m(5.0e-3, "gear_ratio", "1", "UNVERIFIED")

    # --- wrist_coupling: the instrument's coupling matrix as built (per instrument) -------------
    # Each non-zero entry of ActuatorToJointPosition (tool file, "values from the dVRK user guide,
    # appendix C") scales by (1 + 3 %): pulley radii of ~3 mm with 0.05 mm tolerance (1.7 %) plus
    # the 0.4-0.5 mm cable's effective radius on such small pulleys.
    psm_coupling_rel: float = _m(0.03, "wrist_coupling", "1", "UNVERIFIED (pulley radius / cable wrap tolerance)")

    # --- cable_stretch: transmission compliance (motor side vs link side) ----------------------
    # Yaw and pitch: pretensioned ~1 mm steel cables on ~50 mm drums, ~670 Nm/rad per joint.
    psm_cable_yaw_pitch_rad_per_nm: float = _m(
        1.5e-3,
        "cable_stretch",
        "rad/(N m)",
        f"UNVERIFIED (cable EA/L x r^2); {_ERR}: Hwang et al. RA-L 2020 (cable effects 2.96 mm mean)",
    )
    # Insertion: capstan and cable to the carriage, ~20 N/mm.
    psm_cable_insertion_m_per_n: float = _m(5.0e-5, "cable_stretch", "m/N", "UNVERIFIED (20 N/mm)")
    # Wrist-pitch and jaw disks: ~0.5 m of 0.4-0.5 mm cable through the shaft on ~5 mm disks,
    # ~2 N m/rad.
    psm_cable_wrist_rad_per_nm: float = _m(0.5, "cable_stretch", "rad/(N m)", "UNVERIFIED (cable EA/L x r^2)")
    # Roll disk: turns the shaft tube itself (torsion GJ/L ~ 45 N m/rad) through a short cable,
    # ~20 N m/rad.
    psm_cable_roll_rad_per_nm: float = _m(0.05, "cable_stretch", "rad/(N m)", "UNVERIFIED (tube GJ/L)")
    # ECM: the same cable-capstan design as the PSM on larger drums (ftmax 34 vs 17 N m): ~1000 N m/rad.
    ecm_cable_yaw_pitch_rad_per_nm: float = _m(1.0e-3, "cable_stretch", "rad/(N m)", "UNVERIFIED")
    ecm_cable_insertion_m_per_n: float = _m(3.0e-5, "cable_stretch", "m/N", "UNVERIFIED (~33 N/mm)")
    ecm_cable_roll_rad_per_nm: float = _m(2.0e-2, "cable_stretch", "rad/(N m)", "UNVERIFIED (~50 N m/rad)")
    # Spread between instruments of the wrist cables' stiffness (cable pretension, wear): log sigma.
    psm_cable_instrument_log: float = _m(0.2, "cable_stretch", "1 (log)", "UNVERIFIED (per instrument)")

    # --- hysteresis: Dahl friction in each transmission (half-width = friction x compliance) ----
    # Yaw/pitch: ~0.7 Nm of bearing and cable friction on ~670 Nm/rad.
    psm_hyst_yaw_pitch_rad: float = _m(1.0e-3, "hysteresis", "rad", "UNVERIFIED")
    # Insertion: ~3 N of carriage and sterile-adapter friction on ~20 N/mm.
    psm_hyst_insertion_m: float = _m(1.5e-4, "hysteresis", "m", "UNVERIFIED")
    # Wrist-pitch and jaw disks: ~0.09 Nm of friction (a third of the wrist ftmax 0.25-0.33 N m) on
    # ~2 Nm/rad: 2.5 deg at the actuator. The only dVRK figure is the whole-PSM cable-effect error
    # (2.96 mm mean -> 0.65 mm compensated), which at a 10-20 mm wrist lever needs degrees.
    psm_hyst_wrist_rad: float = _m(
        2.5 * _DEG, "hysteresis", "rad", f"{_ERR}: Hwang et al. RA-L 2020 (abstract); joint value UNVERIFIED"
    )
    # Roll disk: ~0.17 N m of friction (roll bearings, the wrist cables twisting inside the shaft)
    # on ~20 N m/rad: 0.5 deg at the disk (0.8 deg at the roll joint).
    psm_hyst_roll_rad: float = _m(0.5 * _DEG, "hysteresis", "rad", "UNVERIFIED")
    # ECM: heavier bearings plus the released brakes' drag, ~2 N m on ~1000 N m/rad.
    ecm_hyst_yaw_pitch_rad: float = _m(2.0e-3, "hysteresis", "rad", "UNVERIFIED")
    ecm_hyst_insertion_m: float = _m(1.5e-4, "hysteresis", "m", "UNVERIFIED")
    # ECM roll: ~0.45 N m of friction (scope in its holder, roll bearing) on ~50 N m/rad.
    ecm_hyst_roll_rad: float = _m(0.5 * _DEG, "hysteresis", "rad", "UNVERIFIED")
    # Spread between instruments of the wrist friction (cable pretension, wear): log sigma.
    psm_hyst_instrument_log: float = _m(0.25, "hysteresis", "1 (log)", "UNVERIFIED (per instrument)")

    # --- compliance: structure, belts and shaft (in the true pose) ------------------------------
    # Parallelogram steel bands: two 0.18 x 12 mm bands, ~0.35 m long, on 20 mm-radius pulleys,
    # 2 EA/L r^2 ~ 1000 N m/rad.
    psm_belt_rad_per_nm: float = _m(1.0 / 1000.0, "compliance", "rad/(N m)", "UNVERIFIED (belt EA/L x r^2)")
    # Yaw link + bearing bending about the two axes the yaw cable does not carry.
    psm_structure_rad_per_nm: float = _m(1.0e-4, "compliance", "rad/(N m)", "UNVERIFIED")
    # Instrument shaft: 8.3 mm tube, EI ~ 20 N m^2 (1/EI); no dVRK shaft-deflection figure exists.
    psm_shaft_inv_ei: float = _m(1.0 / 20.0, "compliance", "1/(N m^2)", f"{_ERR}: shaft deflection UNVERIFIED")
    ecm_belt_rad_per_nm: float = _m(1.0 / 1000.0, "compliance", "rad/(N m)", "UNVERIFIED (as PSM)")
    ecm_structure_rad_per_nm: float = _m(1.0e-4, "compliance", "rad/(N m)", "UNVERIFIED (as PSM)")
    # Endoscope: ~10-12 mm tube with optics, EI ~ 100 N m^2.
    ecm_scope_inv_ei: float = _m(1.0 / 100.0, "compliance", "1/(N m^2)", "UNVERIFIED")

    # --- rcm: the parallelogram's own errors (per robot) ---------------------------------------
    # Belt / pulley ratio (relative): 0.02 mm on 20 mm pulleys plus the band-thickness tolerance.
    psm_rcm_ratio_rel: float = _m(1.5e-3, "rcm", "1", f"UNVERIFIED ({_ERR}: 'Kinematic RCM accuracy: UNVERIFIED')")
    # Link lengths, pivot and hinge positions in the pitch plane.
    psm_rcm_length_m: float = _m(2.0e-4, "rcm", "m", "UNVERIFIED")
    # Assembly angles of link 2 and of the shaft carrier.
    psm_rcm_angle_rad: float = _m(5.0e-4, "rcm", "rad", "UNVERIFIED")
    ecm_rcm_ratio_rel: float = _m(1.5e-3, "rcm", "1", "UNVERIFIED")
    ecm_rcm_length_m: float = _m(3.0e-4, "rcm", "m", "UNVERIFIED")
    ecm_rcm_angle_rad: float = _m(5.0e-4, "rcm", "rad", "UNVERIFIED")

    # --- instrument: per instrument (PSM) / the endoscope (ECM) --------------------------------
    psm_tool_shaft_length_m: float = _m(2.0e-4, "instrument", "m", "UNVERIFIED (shaft length tolerance)")
    psm_tool_dh_length_m: float = _m(5.0e-5, "instrument", "m", "UNVERIFIED (wrist clevis; pitch-yaw 9.1 mm)")
    psm_tool_dh_angle_rad: float = _m(0.3 * _DEG, "instrument", "rad", "UNVERIFIED (wrist pin perpendicularity)")
    psm_shaft_straightness_m: float = _m(1.5e-4, "instrument", "m", "UNVERIFIED (lateral offset of the wrist)")
    psm_shaft_straightness_rad: float = _m(0.1 * _DEG, "instrument", "rad", "UNVERIFIED")
    # Jaw length (pivot to tip, nominal 10.2 mm from dvrk_model).
    psm_jaw_length_m: float = _m(1.0e-4, "instrument", "m", "UNVERIFIED")
    psm_jaw_lateral_m: float = _m(1.0e-4, "instrument", "m", "UNVERIFIED")
    psm_jaw_angle_rad: float = _m(0.3 * _DEG, "instrument", "rad", "UNVERIFIED")
    ecm_scope_length_m: float = _m(3.0e-4, "instrument", "m", "UNVERIFIED")
    ecm_scope_straightness_m: float = _m(2.0e-4, "instrument", "m", "UNVERIFIED")
    ecm_scope_straightness_rad: float = _m(0.2 * _DEG, "instrument", "rad", "UNVERIFIED")

    # --- setup_joints: per-session SUJ potentiometer offsets ------------------------------------
    # Classic: "usually reported within 50 mm cube"; Si less ("loses accuracy once its SUJs are
    # moved"). Per-robot calibration residual plus per-session repeatability; with the Si SUJ's
    # 0.83 m arm to the RCM this gives ~9 mm RMS (median ~6 mm) and ~0.5 deg RMS per arm base.
    suj_prismatic_robot_m: float = _m(1.5e-3, "setup_joints", "m", f"{_ERR}: suj.rst (Classic 50 mm cube; Si less)")
    suj_prismatic_session_m: float = _m(1.0e-3, "setup_joints", "m", f"{_ERR}: suj.rst")
    suj_revolute_robot_rad: float = _m(
        0.2 * _DEG, "setup_joints", "rad", f"{_ERR}: suj.rst; Int J Med Robot 16(6) 2020 (Si)"
    )
    suj_revolute_session_rad: float = _m(0.2 * _DEG, "setup_joints", "rad", f"{_ERR}: suj.rst")

    # -----------------------------------------------------------------------------------------
    @classmethod
    def profile(cls, name: str) -> Magnitudes:
        """A named profile: ``none``, ``rigid``, ``realistic``, ``only:SOURCE`` or ``without:SOURCE``."""
        base = cls()
        magnitude_fields = [f.name for f in fields(cls) if f.name != "name"]
        if name == "realistic":
            return base
        if name == "none":
            keep: set[str] = set()
        elif name == "rigid":
            keep = set(SOURCES["setup_joints"])
        elif name.startswith("only:") or name.startswith("without:"):
            kind, _, source = name.partition(":")
            if source not in SOURCES:
                raise PhysicsError(f'unknown error source "{source}" (known: {", ".join(SOURCES)})')
            chosen = set(SOURCES[source])
            keep = chosen if kind == "only" else set(magnitude_fields) - chosen
        else:
            raise PhysicsError(f'unknown profile "{name}" (known: {", ".join(PROFILES)}, only:SOURCE, without:SOURCE)')
        zeroed = {f: _zero_like(getattr(base, f)) for f in magnitude_fields if f not in keep}
        return replace(base, name=name, **zeroed)

    def describe(self) -> dict[str, Any]:
        """JSON-ready description: every field with its value, unit, source and citation."""
        out: dict[str, Any] = {"name": self.name, "fields": {}}
        for f in fields(self):
            if f.name == "name":
                continue
            out["fields"][f.name] = {
                "value": float(getattr(self, f.name)),
                "unit": f.metadata["unit"],
                "source": f.metadata["source"],
                "cite": f.metadata["cite"],
            }
        out["sources"] = {k: list(v) for k, v in SOURCES.items()}
        return out


def _zero_like(value: Any) -> Any:
    return 0.0 if isinstance(value, float) else value


def _build_sources() -> dict[str, tuple[str, ...]]:
    out: dict[str, list[str]] = {}
    for f in fields(Magnitudes):
        if f.name == "name":
            continue
        out.setdefault(f.metadata["source"], []).append(f.name)
    return {k: tuple(v) for k, v in out.items()}


#: Profiles by name (plus ``only:SOURCE`` and ``without:SOURCE`` for every source).
PROFILES = ("none", "rigid", "realistic")
#: Source name -> the :class:`Magnitudes` fields it sets.
SOURCES: dict[str, tuple[str, ...]] = _build_sources()


# ---------------------------------------------------------------------------------------------
# Mechanism constants (not error magnitudes): geometry of the parallelogram and mass model
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _MassModel:
    """Point masses of one arm (kg) and the parallelogram's dimensions (m). All UNVERIFIED.

    ``l1``: input crank O1-J2 = distance J3-RCM along the shaft; ``l2``: link 2 (O1-RCM along the
    yaw axis); ``h_yaw``: yaw-bearing centre behind the RCM along the yaw axis; ``rail_cg``: the
    shaft carrier's centre of mass ahead of J3 along the shaft; ``tip``: distal mass at the tip.
    """

    l1: float
    l2: float
    h_yaw: float
    m_link1: float
    m_link2: float
    m_link3: float
    rail_cg: float
    m_carriage: float
    carriage_cg: float
    m_shaft: float
    m_tip: float
    hyst_presliding: float = 0.5  # Dahl presliding length as a fraction of the half-width


# Si PSM: ~4.8 kg of mechanism moving with the pitch; carriage with the instrument's back end ~0.9 kg.
_PSM_MASS = _MassModel(
    l1=0.40,
    l2=0.30,
    h_yaw=0.35,
    m_link1=0.8,
    m_link2=0.8,
    m_link3=1.5,
    rail_cg=0.07,
    m_carriage=0.9,
    carriage_cg=0.0,
    m_shaft=0.05,
    m_tip=0.02,
)
# ECM: heavier links; the endoscope with its camera head ~1 kg in the holder (the carriage).
_ECM_MASS = _MassModel(
    l1=0.35,
    l2=0.30,
    h_yaw=0.35,
    m_link1=0.8,
    m_link2=0.8,
    m_link3=1.2,
    rail_cg=0.05,
    m_carriage=1.3,
    carriage_cg=-0.05,
    m_shaft=0.15,
    m_tip=0.03,
)

#: The dVRK user guide's coupling (tool files, "appendix C") for instruments whose packaged file
#: does not carry it: actuator (roll, wrist pitch, jaw1, jaw2 disks) -> joint (roll, pitch, yaw, jaw).
_DEFAULT_COUPLING: dict[str, Array] = {
    "LARGE_NEEDLE_DRIVER": np.array(
        [
            [-1.5632, 0.0, 0.0, 0.0],
            [0.0, 1.0186, 0.0, 0.0],
            [0.0, -0.8306, 0.6089, 0.6089],
            [0.0, 0.0, -1.2177, 1.2177],
        ]
    ),
}

#: Jaw grip: the PID squeezes up to the tool file's jaw ``ftmax`` (0.16 N m for the LND) when the
#: jaw is commanded below 0 (the -20 deg limit "to allow stronger torque").
_JAW_FTMAX_NM = 0.16
_JAW_SQUEEZE_RAD = 0.349066


def _nominal_coupling(psm: PSMKinematics) -> Array:
    try:
        data = _config.load_jsonc(psm.tool.source)
        matrix = data.get("coupling", {}).get("ActuatorToJointPosition")
        if matrix is not None:
            arr = np.asarray(matrix, dtype=np.float64)
            if arr.shape == (4, 4):
                return arr
    except Exception:
        pass
    if psm.tool.name in _DEFAULT_COUPLING:
        return _DEFAULT_COUPLING[psm.tool.name].copy()
    raise PhysicsError(f"{psm.tool.source}: no wrist coupling for instrument {psm.tool.key}")


# ---------------------------------------------------------------------------------------------
# Random draws: fixed-size standard-normal streams per (robot, arm, source), independent of the
# magnitudes, so ablations give the same robot.
# ---------------------------------------------------------------------------------------------

_STREAM_LEN = 48


def _tag(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


def _normals(*key: int | str) -> Array:
    entropy = [(_tag(k) if isinstance(k, str) else int(k) & 0xFFFFFFFF) for k in key]
    return np.random.default_rng(np.random.SeedSequence([_tag("dvstear.sim.physics"), *entropy])).standard_normal(
        _STREAM_LEN
    )


class _Cursor:
    def __init__(self, values: Array) -> None:
        self.values, self.i = values, 0

    def take(self, n: int) -> Array:
        out = self.values[self.i : self.i + n]
        self.i += n
        if len(out) != n:
            raise AssertionError("random stream too short")
        return out.copy()


# ---------------------------------------------------------------------------------------------
# Drawn parameters of one arm
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ArmParams:
    """The drawn physical parameters of one arm with its instrument (SI units).

    ``by_source`` holds every drawn value under its source name (for tests and reports).
    Actuator order: PSM (yaw, pitch, insertion, roll disk, wrist-pitch disk, jaw disk 1, jaw disk 2),
    ECM (yaw, pitch, insertion, roll).
    """

    links: tuple[DHLink, ...]
    bend_T: Array  # constant transform after the roll link (shaft / scope straightness)
    tip_T: Array  # true tool-tip offset (nominal tooltip offset with the instrument's errors)
    rcm: Array  # e1, e2, gamma2_0, gamma3_0, dO1_u, dO1_n, dl1, dl2, dh
    belt_c: Array  # (2,) rad/(N m)
    structure_c: float
    inv_ei: float
    offset: Array  # (n_act,)
    ratio: Array  # (n_act,) relative
    cable_c: Array  # (n_act,)
    hyst_h: Array  # (n_act,)
    coupling_true: Array | None  # (4, 4) as built
    coupling_nom: Array | None  # (4, 4) as configured
    by_source: dict[str, dict[str, Array]] = field(repr=False)  # deviations from the nominal robot

    def is_perfect(self) -> bool:
        """True when every drawn deviation is zero (the ``none`` profile)."""
        return all(not np.any(np.asarray(v) != 0.0) for src in self.by_source.values() for v in src.values())


def _perturb_link(lk: DHLink, z: Array, length: float, angle: float, which: str = "adtT") -> DHLink:
    """``lk`` with errors ``z[0..3]`` x (angle, length, length, angle) added to alpha, a, d, theta.

    ``which`` picks the parameters: ``a`` alpha, ``d`` the DH ``a``, ``t`` the DH ``d``, ``T`` theta.
    """
    kw = {}
    if "a" in which:
        kw["alpha"] = lk.alpha + angle * z[0]
    if "d" in which:
        kw["a"] = lk.a + length * z[1]
    if "t" in which:
        kw["d"] = lk.d + length * z[2]
    if "T" in which:
        kw["theta"] = lk.theta + angle * z[3]
    return replace(lk, **kw)


def _small_T(rotvec: ArrayLike, trans: ArrayLike) -> Array:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix()
    out[:3, 3] = np.asarray(trans, dtype=np.float64)
    return out


def _build_params(
    nominal: PSMKinematics | ECMKinematics,
    m: Magnitudes,
    arm_key: tuple[int | str, ...],
    instr_key: tuple[int | str, ...],
) -> ArmParams:
    """Draw one arm's parameters: ``arm_key`` names the robot's arm, ``instr_key`` its instrument."""
    kind = "PSM" if isinstance(nominal, PSMKinematics) else "ECM"
    p = kind.lower()
    g = lambda name: float(getattr(m, f"{p}_{name}"))  # noqa: E731
    arm = {src: _Cursor(_normals(*arm_key, src)) for src in SOURCES}
    ins = {src: _Cursor(_normals(*instr_key, src)) for src in SOURCES}
    nom_links = nominal.chain.links
    by: dict[str, dict[str, Array]] = {src: {} for src in SOURCES}

    # geometry (arm links 1-3, plus the instrument mount for the PSM / scope holder for the ECM)
    zg = arm["geometry"].take(16)
    links = [_perturb_link(nom_links[i], zg[4 * i : 4 * i + 4], g("dh_length_m"), g("dh_angle_rad")) for i in range(3)]
    mount = _perturb_link(nom_links[3], zg[12:16], g("dh_length_m"), g("dh_angle_rad"), which="ad")
    by["geometry"]["dh"] = np.array([[lk.alpha, lk.a, lk.theta, lk.d] for lk in (*links, mount)]) - np.array(
        [[lk.alpha, lk.a, lk.theta, lk.d] for lk in nom_links[:4]]
    )

    # instrument / endoscope
    zi = ins["instrument"].take(24)
    if isinstance(nominal, PSMKinematics):
        roll = replace(mount, d=mount.d + m.psm_tool_shaft_length_m * zi[0])
        wrist = [
            _perturb_link(nom_links[4 + j], zi[1 + 4 * j : 5 + 4 * j], m.psm_tool_dh_length_m, m.psm_tool_dh_angle_rad)
            for j in range(2)
        ]
        links += [roll, *wrist]
        bend_T = _small_T(
            [m.psm_shaft_straightness_rad * zi[9], m.psm_shaft_straightness_rad * zi[10], 0.0],
            [m.psm_shaft_straightness_m * zi[11], m.psm_shaft_straightness_m * zi[12], 0.0],
        )
        # The frame of the real jaws placed so that the nominal jaw geometry lands on them: a
        # rotation of the jaw direction about the pivot, a lateral offset, and the origin moved
        # along the jaw by the jaw-length error.
        rot = np.array([m.psm_jaw_angle_rad * zi[13], m.psm_jaw_angle_rad * zi[14], 0.0])
        r_mat = Rotation.from_rotvec(rot).as_matrix()
        trans = r_mat @ np.array([0.0, 0.0, m.psm_jaw_length_m * zi[15]]) + np.array(
            [m.psm_jaw_lateral_m * zi[16], m.psm_jaw_lateral_m * zi[17], 0.0]
        )
        tip_T = nominal.tooltip_offset @ _small_T(rot, trans)
        by["instrument"].update(
            shaft_length=np.array(roll.d - nom_links[3].d),
            wrist_dh=np.array([[lk.alpha, lk.a, lk.theta, lk.d] for lk in wrist])
            - np.array([[lk.alpha, lk.a, lk.theta, lk.d] for lk in nom_links[4:6]]),
            bend=bend_T - np.eye(4),
            tip=_small_T(rot, trans) - np.eye(4),
        )
    else:
        scope = replace(mount, d=mount.d + m.ecm_scope_length_m * zi[0])
        links.append(scope)
        bend_T = _small_T(
            [m.ecm_scope_straightness_rad * zi[1], m.ecm_scope_straightness_rad * zi[2], 0.0],
            [m.ecm_scope_straightness_m * zi[3], m.ecm_scope_straightness_m * zi[4], 0.0],
        )
        tip_T = nominal.tip_offset.copy()
        by["instrument"].update(scope_length=np.array(scope.d - nom_links[3].d), bend=bend_T - np.eye(4))

    # rcm: parallelogram
    zr = arm["rcm"].take(9)
    rcm = np.concatenate(
        [
            g("rcm_ratio_rel") * zr[0:2],
            g("rcm_angle_rad") * zr[2:4],
            g("rcm_length_m") * zr[4:9],
        ]
    )
    by["rcm"]["rcm"] = rcm.copy()

    # compliance (per-robot spread of the belts and the structure, log-normal 20 %; the shaft's EI
    # is a property of the instrument model, the same for every instrument of that model)
    zc = arm["compliance"].take(4)
    spread = np.exp(0.2 * zc)
    belt_c = g("belt_rad_per_nm") * spread[0:2]
    structure_c = g("structure_rad_per_nm") * spread[2]
    inv_ei = m.psm_shaft_inv_ei if kind == "PSM" else m.ecm_scope_inv_ei
    by["compliance"].update(belt_c=belt_c.copy(), structure_c=np.array(structure_c), inv_ei=np.array(inv_ei))

    # transmissions
    n_act = 7 if kind == "PSM" else 4
    zo = arm["joint_offsets"].take(n_act)
    zr_ = arm["gear_ratio"].take(n_act)
    zs = arm["cable_stretch"].take(n_act)
    zh = arm["hysteresis"].take(n_act)
    if kind == "PSM":
        offset = np.concatenate(
            [
                m.psm_offset_yaw_pitch_rad * zo[0:2],
                [m.psm_offset_insertion_m * zo[2]],
                m.psm_offset_wrist_actuator_rad * zo[3:7] + m.psm_offset_engagement_rad * ins["joint_offsets"].take(4),
            ]
        )
        ratio = np.concatenate(
            [
                m.psm_ratio_yaw_pitch_rel * zr_[0:2],
                [m.psm_ratio_insertion_rel * zr_[2]],
                m.psm_ratio_wrist_rel * zr_[3:7],
            ]
        )
        # per-robot spread of each transmission (20 % stiffness, 25 % friction), and per instrument
        # of the wrist cables (pretension, wear)
        stiff_spread = np.exp(0.2 * zs)
        instr_stiff = math.exp(m.psm_cable_instrument_log * ins["cable_stretch"].take(1)[0])
        cable_c = np.concatenate(
            [
                m.psm_cable_yaw_pitch_rad_per_nm * stiff_spread[0:2],
                [m.psm_cable_insertion_m_per_n * stiff_spread[2]],
                [m.psm_cable_roll_rad_per_nm * stiff_spread[3] * instr_stiff],
                m.psm_cable_wrist_rad_per_nm * stiff_spread[4:7] * instr_stiff,
            ]
        )
        hyst_spread = np.exp(0.25 * zh)
        instr_fric = math.exp(m.psm_hyst_instrument_log * ins["hysteresis"].take(1)[0])
        hyst_h = np.concatenate(
            [
                m.psm_hyst_yaw_pitch_rad * hyst_spread[0:2],
                [m.psm_hyst_insertion_m * hyst_spread[2]],
                [m.psm_hyst_roll_rad * hyst_spread[3] * instr_fric],
                m.psm_hyst_wrist_rad * hyst_spread[4:7] * instr_fric,
            ]
        )
        assert isinstance(nominal, PSMKinematics)
        coupling_nom: Array | None = _nominal_coupling(nominal)
        assert coupling_nom is not None
        zk = ins["wrist_coupling"].take(16).reshape(4, 4)
        coupling_true: Array | None = coupling_nom * (1.0 + m.psm_coupling_rel * zk)
        by["wrist_coupling"]["coupling_true"] = coupling_nom * m.psm_coupling_rel * zk
    else:
        offset = np.array(
            [
                m.ecm_offset_yaw_pitch_rad * zo[0],
                m.ecm_offset_yaw_pitch_rad * zo[1],
                m.ecm_offset_insertion_m * zo[2],
                m.ecm_offset_roll_rad * zo[3],
            ]
        )
        ratio = np.array(
            [
                m.ecm_ratio_rel * zr_[0],
                m.ecm_ratio_rel * zr_[1],
                m.ecm_ratio_insertion_rel * zr_[2],
                m.ecm_ratio_rel * zr_[3],
            ]
        )
        stiff_spread = np.exp(0.2 * zs)
        cable_c = (
            np.array(
                [
                    m.ecm_cable_yaw_pitch_rad_per_nm,
                    m.ecm_cable_yaw_pitch_rad_per_nm,
                    m.ecm_cable_insertion_m_per_n,
                    m.ecm_cable_roll_rad_per_nm,
                ]
            )
            * stiff_spread
        )
        hyst_h = np.array(
            [m.ecm_hyst_yaw_pitch_rad, m.ecm_hyst_yaw_pitch_rad, m.ecm_hyst_insertion_m, m.ecm_hyst_roll_rad]
        ) * np.exp(0.25 * zh)
        coupling_nom = coupling_true = None
    by["joint_offsets"]["offset"] = offset.copy()
    by["gear_ratio"]["ratio"] = ratio.copy()
    by["cable_stretch"]["cable_c"] = cable_c.copy()
    by["hysteresis"]["hyst_h"] = hyst_h.copy()
    return ArmParams(
        links=tuple(links),
        bend_T=bend_T,
        tip_T=tip_T,
        rcm=rcm,
        belt_c=belt_c,
        structure_c=float(structure_c),
        inv_ei=float(inv_ei),
        offset=offset,
        ratio=ratio,
        cable_c=cable_c,
        hyst_h=hyst_h,
        coupling_true=coupling_true,
        coupling_nom=coupling_nom,
        by_source=by,
    )


# ---------------------------------------------------------------------------------------------
# Small vectorised helpers
# ---------------------------------------------------------------------------------------------


def _cross(a: Array, b: Array) -> Array:
    """``np.cross`` of (..., 3) arrays, the same products and differences written out: np.cross's
    axis handling costs more than the arithmetic on the twin's small stacks (6 % of the test
    suite's time went into it, profiled)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _rot_about(v: Array, k: Array, ang: Array) -> Array:
    """Rotate vectors ``v`` (N, 3) about the unit axes ``k`` (N, 3) by ``ang`` (N,) (Rodrigues)."""
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    kv = np.einsum("ij,ij->i", k, v)[:, None]
    return v * c + _cross(k, v) * s + k * kv * (1.0 - c)


def _rotvec_matrices(w: Array) -> Array:
    return Rotation.from_rotvec(w).as_matrix()


def _translate(T: Array, t: Array) -> Array:
    out = np.array(T, copy=True)
    out[..., :3, 3] += t
    return out


def _dot(a: Array, b: Array) -> Array:
    return np.einsum("ij,ij->i", a, b)


def _dahl(x: Array, delta: Array) -> Array:
    """Normalised Dahl friction state z in [-1, 1] along paths ``x`` (N, m); ``delta`` (m,) > 0.

    ``dz/dx = (1 - z sgn(dx)) / delta`` (Dahl 1968, exponent 1), solved exactly per sample:
    ``z_k = a_k z_{k-1} + sgn(dx_k) (1 - a_k)`` with ``a_k = exp(-|dx_k| / delta)``, z = 0 at the
    first sample (after homing). Rate-independent; the linear recurrence is summed in closed form
    over chunks of at most 500 presliding lengths of path (exp(550) is finite).
    """
    n, mcols = x.shape
    out = np.zeros_like(x)
    if n < 2:
        return out
    dx = np.diff(x, axis=0, prepend=x[:1])
    for col in range(mcols):
        if not delta[col] > 0.0:
            continue
        u = np.minimum(np.abs(dx[:, col]) / delta[col], 50.0)
        b = np.sign(dx[:, col]) * (-np.expm1(-u))
        cum = np.cumsum(u)
        chunk = np.floor(cum / 500.0)
        starts = np.flatnonzero(np.diff(chunk, prepend=-1.0))
        ends = np.append(starts[1:], n)
        z_prev, c_prev = 0.0, 0.0
        col_out = out[:, col]
        for st, en in zip(starts.tolist(), ends.tolist(), strict=True):
            w = np.exp(cum[st:en] - c_prev)
            zc = (z_prev + np.cumsum(b[st:en] * w)) / w
            col_out[st:en] = zc
            z_prev, c_prev = float(zc[-1]), float(cum[en - 1])
    return out


def _check_gravity(gravity_base: ArrayLike, n: int) -> Array:
    g = np.asarray(gravity_base, dtype=np.float64)
    if g.shape not in ((3,), (n, 3)):
        raise PhysicsError(f"gravity_base must have shape (3,) or ({n}, 3), got {g.shape}")
    norm = np.linalg.norm(g, axis=-1)
    if not np.all(np.isfinite(g)) or np.any((norm > 1e-9) & (np.abs(norm - 1.0) > 1e-3)):
        raise PhysicsError("gravity_base must be a unit vector (or zero for no gravity)")
    return np.broadcast_to(g, (n, 3)) * G


# ---------------------------------------------------------------------------------------------
# One arm
# ---------------------------------------------------------------------------------------------


class ArmPhysics:
    """One arm (``kind`` "PSM" or "ECM") of one drawn robot, with its current instrument.

    Attributes: ``kind``, ``name``, ``nominal`` (the configured kinematics the console uses),
    ``params`` (:class:`ArmParams`), ``gravity_base_default`` (gravity direction in the arm's base
    frame for the packaged setup-joint position), ``tracked_point`` (the jaw tip in the tool frame
    for a PSM; a point on the scope 10 mm off its axis, 20 mm behind the tip, for the ECM).
    """

    def __init__(
        self,
        kind: str,
        name: str,
        nominal: PSMKinematics | ECMKinematics,
        params: ArmParams,
        gravity_base_default: Array,
        instrument_seed: int | None = None,
    ) -> None:
        if kind not in ("PSM", "ECM"):
            raise PhysicsError(f'arm kind must be "PSM" or "ECM", got "{kind}"')
        self.kind = kind
        self.name = name
        self.nominal = nominal
        self.params = params
        self.instrument_seed = instrument_seed
        self.gravity_base_default = np.asarray(gravity_base_default, dtype=np.float64)
        self.mass = _PSM_MASS if kind == "PSM" else _ECM_MASS
        self._n = len(nominal.chain)
        self._perfect = params.is_perfect()
        links = nominal.chain.links
        # Geometry of the pitch plane in frame 1 (after the yaw joint): the yaw axis is z1, the
        # pitch axis k1 = RotX(alpha2) e_z; link 2 of the parallelogram runs along the yaw axis.
        a2 = links[1].alpha
        self._k1 = np.array([0.0, -math.sin(a2), math.cos(a2)])
        self._u1 = np.array([0.0, 0.0, 1.0])
        self._back = -(links[2].offset + links[2].d)  # carriage distance behind the RCM at q3 = 0
        self._reach = links[2].offset + links[2].d + links[3].d  # RCM -> wrist/tip minus q3
        if isinstance(nominal, PSMKinematics):
            self.tracked_point = instrument_geometry(nominal).jaw_tip_psm
        else:
            self.tracked_point = np.array([0.01, 0.0, -0.02])
        if params.coupling_true is not None:
            self._c_true_inv = np.linalg.inv(params.coupling_true)

    # -- validation --------------------------------------------------------------------------
    def _joints(self, q_link: ArrayLike) -> tuple[Array, bool]:
        q = np.asarray(q_link, dtype=np.float64)
        single = q.ndim == 1
        q2 = np.atleast_2d(q)
        if q2.ndim != 2 or q2.shape[1] != self._n:
            raise PhysicsError(
                f"{self.name}: expected joint values of shape ({self._n},) or (N, {self._n}), got {q.shape}"
            )
        if not np.all(np.isfinite(q2)):
            raise PhysicsError(f"{self.name}: joint values contain NaN or infinite values")
        return q2, single

    # -- loads (nominal geometry) --------------------------------------------------------------
    def _loads(self, q: Array, g0: Array, load_kg: float) -> dict[str, Array]:
        """Point masses in the base frame and the loads they put on belts, structure, shaft, joints."""
        mm = self.mass
        frames = self.nominal.chain.frames(q)  # (N, n, 4, 4), base frame, origin at the RCM
        u = frames[:, 0, :3, 2]  # yaw axis
        k = np.einsum("nij,j->ni", frames[:, 0, :3, :3], self._k1)  # pitch axis
        s = frames[:, 2, :3, 2]  # shaft direction, into the patient
        o1 = -mm.l2 * u
        j2 = o1 - mm.l1 * s
        j3 = -mm.l1 * s
        p_link1 = o1 - 0.5 * mm.l1 * s
        p_link2 = j2 + 0.5 * mm.l2 * u
        p_link3 = j3 + mm.rail_cg * s
        p_carr = frames[:, 2, :3, 3] + mm.carriage_cg * s
        if isinstance(self.nominal, PSMKinematics):
            tip_T = frames[:, -1] @ self.nominal.tooltip_offset
            p_tip = tip_T[:, :3, :3] @ self.tracked_point + tip_T[:, :3, 3]
        else:
            p_tip = frames[:, 3, :3, 3]
        p_shaft = 0.5 * (p_carr + p_tip)
        m_tip = mm.m_tip + load_kg
        f_tip = m_tip * g0

        # belts: gravity moment about k through J2 (link 2 and everything it carries) and J3
        def moment(points: list[tuple[Array, float]], about: Array) -> Array:
            total = np.zeros_like(g0)
            for p, mass in points:
                total += _cross(p - about, mass * g0)
            return total

        distal3 = [(p_link3, mm.m_link3), (p_carr, mm.m_carriage), (p_shaft, mm.m_shaft), (p_tip, m_tip)]
        tau_b2 = _dot(k, moment(distal3, j3))
        tau_b1 = _dot(k, moment([(p_link2, mm.m_link2), *distal3], j2))
        everything = [(p_link1, mm.m_link1), (p_link2, mm.m_link2), *distal3]
        p_yaw = -mm.h_yaw * u
        m_yaw = moment(everything, p_yaw)
        m_struct = m_yaw - _dot(m_yaw, u)[:, None] * u  # the yaw cable carries the u component
        f_perp = f_tip - _dot(f_tip, s)[:, None] * s
        return {
            "frames": frames, "u": u, "k": k, "s": s, "o1": o1, "j2": j2, "p_yaw": p_yaw,
            "tau_b1": tau_b1, "tau_b2": tau_b2, "m_struct": m_struct, "f_perp": f_perp,
            "points": everything, "p_link1": p_link1, "p_tip": p_tip, "m_tip": np.array(m_tip),
        }  # fmt: skip

    def _generalized_gravity(self, q: Array, g0: Array, load_kg: float) -> tuple[Array, Array]:
        """Torques gravity exerts on each joint (virtual work) and the diagonal of the inertia."""
        ld = self._loads(q, g0, load_kg)
        u, k, s, o1, j2 = ld["u"], ld["k"], ld["s"], ld["o1"], ld["j2"]
        n = q.shape[0]
        tau = np.zeros((n, self._n))
        inertia = np.zeros((n, self._n))
        moving_ins = ld["points"][3:]  # carriage, shaft, tip move with the insertion
        for idx, (p, mass) in enumerate(ld["points"]):
            dyaw = _cross(u, p)
            if idx == 0:
                dpitch = _cross(k, p - o1)
            elif idx == 1:
                dpitch = _cross(k, j2 - o1)  # link 2 translates with the crank
            else:
                dpitch = _cross(k, p)  # the shaft carrier turns about the RCM
            w = mass * g0
            tau[:, 0] += _dot(dyaw, w)
            tau[:, 1] += _dot(dpitch, w)
            inertia[:, 0] += mass * _dot(dyaw, dyaw)
            inertia[:, 1] += mass * _dot(dpitch, dpitch)
        for _, mass in moving_ins:
            tau[:, 2] += mass * _dot(s, g0)
            inertia[:, 2] += mass
        if self.kind == "PSM" and load_kg > 0.0:
            frames, p_tip = ld["frames"], ld["p_tip"]
            w = load_kg * g0
            for j in (3, 4, 5):
                tau[:, j] = _dot(_cross(frames[:, j, :3, 2], p_tip - frames[:, j, :3, 3]), w)
        return tau, inertia

    # -- the true pose -------------------------------------------------------------------------
    def true_pose(self, q_link: ArrayLike, gravity_base: ArrayLike, load_kg: float = 0.0) -> Array:
        """TRUE pose of the control point in the arm's NOMINAL base (RCM) frame.

        Parameters
        ----------
        q_link : array_like, shape (n,) or (N, n)
            True link positions (rad, m), dVRK joint order.
        gravity_base : array_like, shape (3,) or (N, 3)
            Unit direction of gravity in the nominal base frame (zero: no gravity).
        load_kg : float
            Mass held at the tip (kg).

        Returns
        -------
        ndarray, shape (4, 4) or (N, 4, 4)
            Comparable with ``nominal.fk``; equal to it for a perfect arm. For a PSM the frame is
            fixed to the real jaws such that the nominal instrument geometry (``jaw_tip_psm``)
            lands on the real parts.
        """
        q, single = self._joints(q_link)
        if load_kg < 0.0 or not math.isfinite(load_kg):
            raise PhysicsError(f"load_kg must be >= 0, got {load_kg}")
        g0 = _check_gravity(gravity_base, q.shape[0])
        if self._perfect:
            out = self.nominal.fk(q)
            return out[0] if single else out
        out = self._true_pose(q, g0, float(load_kg))
        return out[0] if single else out

    def _true_pose(self, q: Array, g0: Array, load_kg: float) -> Array:
        prm, mm = self.params, self.mass
        links = prm.links
        n = q.shape[0]
        needs_loads = bool(np.any(prm.belt_c != 0.0) or prm.structure_c != 0.0 or prm.inv_ei != 0.0)
        ld = self._loads(q, g0, load_kg) if needs_loads else None

        # parallelogram in frame 1 (nominal directions; errors are small)
        phi = q[:, 1]
        t12_nom = links[1].transform(phi)  # only for the shaft direction
        s1 = (t12_nom @ self.nominal.chain.links[2].transform(np.zeros(n)))[:, :3, 2]
        k1 = np.broadcast_to(self._k1, (n, 3))
        u1 = np.broadcast_to(self._u1, (n, 3))
        e1, e2, g20, g30, do_u, do_n, dl1, dl2, dh = prm.rcm
        beta1 = prm.belt_c[0] * ld["tau_b1"] if ld is not None else 0.0
        beta2 = prm.belt_c[1] * ld["tau_b2"] if ld is not None else 0.0
        gamma2 = e1 * phi + g20 + beta1
        gamma3 = gamma2 + e2 * phi + g30 + beta2
        n_u = _cross(k1, u1)
        o1 = -mm.l2 * u1 + do_u * u1 + do_n * n_u
        j2 = o1 - (mm.l1 + dl1) * s1
        j3 = j2 + (mm.l2 + dl2) * _rot_about(u1, k1, gamma2)
        st = _rot_about(s1, k1, gamma3)
        pivot1 = j3 + mm.l1 * st + dh * _cross(k1, st)  # where the true shaft line passes

        t01 = links[0].transform(q[:, 0])
        t12 = _translate(links[1].transform(phi + gamma3), pivot1)
        t04 = t01 @ t12 @ links[2].transform(q[:, 2]) @ links[3].transform(q[:, 3])

        # shaft / scope bending: clamped in the carriage, propped by the cannula at the RCM
        if ld is not None and prm.inv_ei != 0.0:
            a = np.maximum(self._back - q[:, 2], 0.05)
            b = np.maximum(q[:, 2] + self._reach, 0.0)
            f = ld["f_perp"]
            f_norm = np.linalg.norm(f, axis=1)
            defl = prm.inv_ei * (b**2 * (3.0 * a + 4.0 * b) / 12.0)[:, None] * f
            slope = prm.inv_ei * f_norm * b * (a + 2.0 * b) / 4.0
            s0 = t04[:, :3, 2]
            axis = _cross(s0, f)
            axis_n = np.linalg.norm(axis, axis=1)
            ok = axis_n > 1e-12
            w = np.zeros((n, 3))
            w[ok] = axis[ok] / axis_n[ok, None] * slope[ok, None]
            r = _rotvec_matrices(w)
            t04 = t04.copy()
            t04[:, :3, :3] = r @ t04[:, :3, :3]
            t04[:, :3, 3] += defl
        t_tip = t04 @ prm.bend_T
        if self.kind == "PSM":
            t_tip = t_tip @ links[4].transform(q[:, 4]) @ links[5].transform(q[:, 5]) @ prm.tip_T
        else:
            t_tip = t_tip @ prm.tip_T

        # yaw link and bearing: rotation about the yaw-bearing point under the moment it carries
        if ld is not None and prm.structure_c != 0.0:
            w = prm.structure_c * ld["m_struct"]
            r = _rotvec_matrices(w)
            p_yaw = ld["p_yaw"]
            t_new = np.empty_like(t_tip)
            t_new[:, :3, :3] = r @ t_tip[:, :3, :3]
            t_new[:, :3, 3] = np.einsum("nij,nj->ni", r, t_tip[:, :3, 3] - p_yaw) + p_yaw
            t_new[:, 3] = t_tip[:, 3]
            t_tip = t_new
        return t_tip

    # -- reported joints -----------------------------------------------------------------------
    def reported_joints(
        self,
        t_s: ArrayLike,
        q_link: ArrayLike,
        gravity_base: ArrayLike,
        load_kg: float = 0.0,
        jaw: ArrayLike | None = None,
    ) -> Array:
        """Joint values the console reports (``measured_js``) along a TRUE link trajectory.

        Parameters
        ----------
        t_s : array_like, shape (N,)
            Sample times (s), strictly increasing, dense (>= 200 Hz) so that accelerations and
            the friction state follow the motion.
        q_link : array_like, shape (N, n)
            True link positions along the trajectory (rad, m).
        gravity_base : array_like, shape (3,) or (N, 3)
            Unit gravity direction in the nominal base frame.
        load_kg : float
            Mass held at the tip (kg).
        jaw : array_like, shape (N,), optional
            PSM only: the jaw angle the console commands (rad). The jaws physically stop at 0;
            below 0 the controller squeezes with a torque growing to the jaw ``ftmax`` at -20 deg.
            Default: closed, not squeezing (0).

        Returns
        -------
        ndarray, shape (N, n)
            Deterministic (no noise). See :meth:`reported_joints_and_jaw` for the jaw reading.
        """
        return self.reported_joints_and_jaw(t_s, q_link, gravity_base, load_kg, jaw)[0]

    def reported_joints_and_jaw(
        self,
        t_s: ArrayLike,
        q_link: ArrayLike,
        gravity_base: ArrayLike,
        load_kg: float = 0.0,
        jaw: ArrayLike | None = None,
    ) -> tuple[Array, Array | None]:
        """As :meth:`reported_joints`, plus the reported jaw angle (PSM; ``None`` for the ECM)."""
        q, _ = self._joints(q_link)
        n = q.shape[0]
        t = np.asarray(t_s, dtype=np.float64)
        if t.shape != (n,):
            raise PhysicsError(f"{self.name}: t_s must have shape ({n},), got {t.shape}")
        if n > 1 and not np.all(np.diff(t) > 0.0):
            raise PhysicsError(f"{self.name}: t_s must be strictly increasing")
        if load_kg < 0.0 or not math.isfinite(load_kg):
            raise PhysicsError(f"load_kg must be >= 0, got {load_kg}")
        g0 = _check_gravity(gravity_base, n)
        if jaw is None:
            jaw_cmd = np.zeros(n)
        else:
            jaw_cmd = np.asarray(jaw, dtype=np.float64)
            if jaw_cmd.shape != (n,):
                raise PhysicsError(f"{self.name}: jaw must have shape ({n},), got {jaw_cmd.shape}")
        jaw_true = np.maximum(jaw_cmd, 0.0)
        if self._perfect:
            return q.copy(), (jaw_true.copy() if self.kind == "PSM" else None)
        prm = self.params
        if n > 1:
            qd = np.gradient(q, t, axis=0)
            qdd = np.gradient(qd, t, axis=0)
        else:
            qdd = np.zeros_like(q)

        # torque each transmission must supply: against gravity, plus the inertial torque
        if np.any(prm.cable_c != 0.0):
            tau_g, inertia = self._generalized_gravity(q, g0, float(load_kg))
            need = inertia * qdd - tau_g
        else:
            need = np.zeros_like(q)
        half = self.mass.hyst_presliding

        if self.kind == "ECM":
            act = q.copy()
            motor = act + prm.cable_c * need
            if np.any(prm.hyst_h != 0.0):
                motor += prm.hyst_h * _dahl(act, half * np.where(prm.hyst_h > 0, prm.hyst_h, 1.0))
            enc = (1.0 + prm.ratio) * motor + prm.offset
            return enc, None

        # PSM: arm actuators 1-3 (one per joint)
        arm = q[:, :3]
        motor_arm = arm + prm.cable_c[:3] * need[:, :3]
        # wrist: instrument disks through the as-built coupling
        w = np.column_stack([q[:, 3:6], jaw_true])
        c_true, c_nom = prm.coupling_true, prm.coupling_nom
        assert c_true is not None and c_nom is not None
        act_w = w @ self._c_true_inv.T
        grip = _JAW_FTMAX_NM * np.clip(-jaw_cmd / _JAW_SQUEEZE_RAD, 0.0, 1.0)
        tau_w = np.column_stack([need[:, 3:6], -grip])  # the jaw motor squeezes towards negative
        tau_act = tau_w @ c_true  # tau_act = C^T tau_joint
        motor_w = act_w + prm.cable_c[3:] * tau_act
        act_all = np.column_stack([arm, act_w])
        motor = np.column_stack([motor_arm, motor_w])
        if np.any(prm.hyst_h != 0.0):
            motor += prm.hyst_h * _dahl(act_all, half * np.where(prm.hyst_h > 0, prm.hyst_h, 1.0))
        enc = (1.0 + prm.ratio) * motor + prm.offset
        wrist_rep = enc[:, 3:] @ c_nom.T
        reported = np.column_stack([enc[:, :3], wrist_rep[:, :3]])
        return reported, wrist_rep[:, 3]


# ---------------------------------------------------------------------------------------------
# One robot
# ---------------------------------------------------------------------------------------------


def _default_instrument_seed(arm: str) -> int:
    digits = "".join(ch for ch in arm if ch.isdigit())
    return int(digits) if digits else _tag(arm) & 0xFFFF


def _gravity_default(cart: PatientCart, arm: str) -> Array:
    try:
        cart_T_base = cart.suj[arm].fk()
    except DvstearError:
        return np.array([0.0, 0.0, -1.0])
    return cart_T_base[:3, :3].T @ np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class RobotPhysics:
    """One physical robot: its PSMs (with their current instruments) and its ECM."""

    psm: dict[str, ArmPhysics]
    ecm: ArmPhysics
    magnitudes: Magnitudes
    robot_seed: int
    cart: PatientCart = field(repr=False)

    def with_instrument(self, arm: str, instrument_seed: int) -> RobotPhysics:
        """The same robot after an instrument swap on ``arm``: new tool errors, arm errors kept.

        What changes is the instrument's own: shaft length, wrist DH, shaft straightness, jaws
        (source ``instrument``), the as-built wrist coupling (``wrist_coupling``), the input-disk
        engagement offsets (part of ``joint_offsets``) and the wrist cables' stiffness and friction
        (per-instrument factors in ``cable_stretch`` and ``hysteresis``). The arm's geometry,
        RCM, compliance, ratios and its own sensor offsets are kept. Instrument ``k`` of this
        robot's lab is the same physical instrument whichever arm holds it; the instrument that
        came with ``PSMk`` is number ``k``.
        """
        if arm not in self.psm:
            raise PhysicsError(f'no PSM "{arm}" on this robot (has {", ".join(self.psm)})')
        new = dict(self.psm)
        new[arm] = _make_psm(self.magnitudes, self.robot_seed, self.cart, arm, int(instrument_seed))
        return replace(self, psm=new)

    def arm(self, name: str) -> ArmPhysics:
        if name == "ECM":
            return self.ecm
        try:
            return self.psm[name]
        except KeyError:
            raise PhysicsError(f'no arm "{name}" on this robot (has ECM, {", ".join(self.psm)})') from None


def _make_psm(m: Magnitudes, robot_seed: int, cart: PatientCart, name: str, instrument_seed: int) -> ArmPhysics:
    nominal = cart.psm(name)
    params = _build_params(
        nominal, m, (int(robot_seed), "arm", name), (int(robot_seed), "instrument", int(instrument_seed))
    )
    return ArmPhysics("PSM", name, nominal, params, _gravity_default(cart, name), instrument_seed=instrument_seed)


def draw_robot(m: Magnitudes, robot_seed: int, cart: PatientCart, psm_names: tuple[str, ...]) -> RobotPhysics:
    """Draw one physical robot (deterministic per ``robot_seed``).

    Every random number is drawn whatever the magnitudes (fixed-length streams per robot, arm and
    source), so an ablation profile gives the same robot as ``realistic`` with the other sources off.
    """
    psms = {name: _make_psm(m, robot_seed, cart, name, _default_instrument_seed(name)) for name in psm_names}
    ecm_params = _build_params(cart.ecm, m, (int(robot_seed), "arm", "ECM"), (int(robot_seed), "endoscope", "ECM"))
    ecm = ArmPhysics("ECM", "ECM", cart.ecm, ecm_params, _gravity_default(cart, "ECM"))
    return RobotPhysics(psm=psms, ecm=ecm, magnitudes=m, robot_seed=int(robot_seed), cart=cart)


def draw_setup_joint_errors(
    m: Magnitudes, robot_seed: int, setup_name: str, session: int, cart: PatientCart
) -> dict[str, Array]:
    """Setup-joint potentiometer offsets for one (robot, setup, session): reported = true + offset.

    Returns arm name -> offsets of its ACTIVE setup joints in dVRK order (m for prismatic, rad for
    revolute): a per-robot calibration residual plus a per-session part (pot repeatability and
    the arm settling as the brakes lock).
    """
    out: dict[str, Array] = {}
    for arm_name, suj in cart.suj.arms.items():
        active = [lk for lk in suj.chain.links if lk.mode != "passive"]
        z_robot = _normals(int(robot_seed), "suj", arm_name)
        z_sess = _normals(int(robot_seed), "suj-session", arm_name, setup_name, int(session))
        vals = []
        for i, lk in enumerate(active):
            if lk.joint_type == "prismatic":
                vals.append(m.suj_prismatic_robot_m * z_robot[i] + m.suj_prismatic_session_m * z_sess[i])
            else:
                vals.append(m.suj_revolute_robot_rad * z_robot[i] + m.suj_revolute_session_rad * z_sess[i])
        out[arm_name] = np.array(vals, dtype=np.float64)
    return out


# ---------------------------------------------------------------------------------------------
# Realism check: the tracker protocol of dvrk-errors.md
# ---------------------------------------------------------------------------------------------

#: Workspace of the real measurement (dvrk-errors.md): 217 x 105 x 191 mm.
TRACKER_BOX_M = (0.217, 0.105, 0.191)
#: Optical tracker noise per axis (m): an NDI Polaris is specified at ~0.25 mm RMS (3D); UNVERIFIED
#: for that data set's marker and distance.
TRACKER_NOISE_M = 0.15e-3


def _min_jerk_path(
    q_poses: Array, v_max: Array, rate_hz: float, dwell_s: float
) -> tuple[Array, Array, NDArray[np.intp]]:
    """Minimum-jerk moves from pose to pose with a dwell at each; returns t, q and recorded indices."""
    segs, rec = [q_poses[:1].repeat(int(dwell_s * rate_hz), axis=0)], []
    count = segs[0].shape[0]
    rec.append(count - 1)
    dt = 1.0 / rate_hz
    for a, b in itertools.pairwise(q_poses):
        dur = max(0.3, float(np.max(np.abs(b - a) / v_max)) * 1.875)  # min-jerk peak speed 1.875x mean
        steps = max(2, math.ceil(dur / dt))
        tau = np.arange(1, steps + 1) / steps
        sblend = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        move = a + sblend[:, None] * (b - a)
        hold = np.repeat(b[None], int(dwell_s * rate_hz), axis=0)
        segs += [move, hold]
        count += move.shape[0] + hold.shape[0]
        rec.append(count - 1)
    q = np.concatenate(segs)
    t = np.arange(q.shape[0]) / rate_hz
    return t, q, np.array(rec)


def _psm_poses(arm: ArmPhysics, rng: np.random.Generator, n: int, center: Array) -> Array:
    nominal = arm.nominal
    assert isinstance(nominal, PSMKinematics)
    lo, hi = nominal.chain.lower, nominal.chain.upper
    half = 0.5 * np.array(TRACKER_BOX_M)
    out: list[Array] = []
    tries = 0
    while len(out) < n:
        tries += 1
        if tries > 50 * n:
            raise PhysicsError("tracker protocol: could not find reachable poses in the workspace")
        p = center + rng.uniform(-half, half)
        r = float(np.linalg.norm(p))
        # a first guess: the shaft pointing at p, wrist joints drawn over their range; then the
        # nominal IK puts the jaw pivot exactly at p with that orientation
        q0 = np.zeros(6)
        q0[0], q0[1] = _yaw_pitch_for_direction(nominal, p / r)
        q0[2] = r - arm._reach
        q0[3] = rng.uniform(-np.pi, np.pi)
        q0[4] = rng.uniform(lo[4], hi[4]) * 0.95
        q0[5] = rng.uniform(lo[5], hi[5]) * 0.95
        if not nominal.chain.within_limits(q0, tol=0.0):
            continue
        target = nominal.fk(q0)
        target[:3, 3] = p
        try:
            q = nominal.ik(target, q_ref=q0)
        except DvstearError:
            continue
        if np.max(np.abs(q[3:] - q0[3:])) > 0.5:
            continue
        out.append(q)
    return np.array(out)


def _yaw_pitch_for_direction(nominal: PSMKinematics | ECMKinematics, s_dir: Array) -> tuple[float, float]:
    """Yaw and pitch that point the shaft (z3) along ``s_dir``: z3 = (c1 s2, -c2, s1 s2) in the RCM
    frame with theta_i = q_i + offset_i (dVRK PSM/ECM structure), on the branch sin(theta2) < 0."""
    links = nominal.chain.links
    c2 = float(np.clip(-s_dir[1], -1.0, 1.0))
    s2 = -math.sqrt(max(0.0, 1.0 - c2 * c2))
    theta2 = math.atan2(s2, c2)
    theta1 = math.atan2(s_dir[2] / s2, s_dir[0] / s2) if abs(s2) > 1e-12 else links[0].offset
    return theta1 - links[0].offset - links[0].theta, theta2 - links[1].offset - links[1].theta


def _ecm_poses(arm: ArmPhysics, rng: np.random.Generator, n: int) -> Array:
    lo, hi = arm.nominal.chain.lower, arm.nominal.chain.upper
    q = np.column_stack(
        [
            rng.uniform(-0.6, 0.6, n),
            rng.uniform(-0.5, 0.5, n),
            rng.uniform(0.05, 0.20, n),
            rng.uniform(-1.2, 1.2, n),
        ]
    )
    return np.clip(q, lo, hi)


def _kabsch(p_from: Array, p_to: Array) -> tuple[Array, Array]:
    ca, cb = p_from.mean(0), p_to.mean(0)
    h = (p_from - ca).T @ (p_to - cb)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, cb - r @ ca


def tracker_protocol_poses(arm: ArmPhysics, rng: np.random.Generator, n_poses: int = 500) -> Array:
    """The protocol's random joint vectors (N, n) on the NOMINAL arm (see :func:`tracker_protocol_residual`)."""
    if arm.kind == "PSM":
        return _psm_poses(arm, rng, n_poses, np.array([0.0, 0.0, -0.15]))
    return _ecm_poses(arm, rng, n_poses)


def tracker_protocol_residual(
    arm: ArmPhysics,
    rng: np.random.Generator,
    n_poses: int = 500,
    gravity_base: ArrayLike | None = None,
    load_kg: float = 0.0,
    rate_hz: float = 200.0,
    dwell_s: float = 0.1,
    poses: ArrayLike | None = None,
    tracked_point: ArrayLike | None = None,
    tracker_noise_m: float = TRACKER_NOISE_M,
) -> dict[str, Any]:
    """Reproduce the optical-tracker measurement of dvrk-errors.md on a drawn arm.

    PSM: ``n_poses`` random jaw-pivot positions in a 217 x 105 x 191 mm box (x, y, z of the RCM
    frame) centred 150 mm beyond the RCM along -z (the shaft direction at zero yaw and pitch),
    wrist joints over 95 % of their range, joint values from the nominal IK; a minimum-jerk
    trajectory through them in the order drawn, sampled at ``rate_hz``, with a dwell of
    ``dwell_s`` at each pose where the sample is taken. ECM: random joints (yaw +-0.6, pitch +-0.5 rad, insertion
    50-200 mm, roll +-1.2 rad). The tracked point is ``arm.tracked_point``. The console's
    ``fk(reported joints)`` is compared with the true tracked point after the best rigid fit of
    tracker-to-base (6 DOF) and the point's position on the tool (3 DOF): Kabsch, then
    ``scipy.optimize.least_squares``.

    ``poses`` (from :func:`tracker_protocol_poses`) replaces the random draw, so that one pose
    set can be reused across robots (the poses depend only on the nominal arm and ``rng``).

    Returns a dict with ``mean_mm``, ``median_mm``, ``p95_mm``, ``max_mm``, ``rms_mm`` (after the
    fit), ``angle_mean_deg`` (orientation left after the same base fit and the best constant
    tool-side rotation), ``raw_mean_mm``, ``raw_max_mm``
    (no fit; nominal point), and ``n_poses``. ``tracked_point`` overrides ``arm.tracked_point``;
    ``tracker_noise_m`` (per axis, drawn from ``rng``) is the tracker's own noise, as in the real
    measurement (0 to see the robot alone).
    """
    g = arm.gravity_base_default if gravity_base is None else np.asarray(gravity_base, dtype=np.float64)
    q_poses = tracker_protocol_poses(arm, rng, n_poses) if poses is None else arm.nominal.chain.check_joints(poses)
    if arm.kind == "PSM":
        v_max = np.array([1.0, 1.0, 0.15, 5.0, 4.0, 4.0])
    else:
        v_max = np.array([0.5, 0.5, 0.1, 1.5])
    t, q_traj, rec = _min_jerk_path(q_poses, v_max, rate_hz, dwell_s)
    q_rep = arm.reported_joints(t, q_traj, g, load_kg)[rec]
    q_true = q_traj[rec]
    true_T = arm.true_pose(q_true, g, load_kg)
    point = np.asarray(arm.tracked_point if tracked_point is None else tracked_point, dtype=np.float64)
    p_true = true_T[:, :3, :3] @ point + true_T[:, :3, 3]
    if tracker_noise_m > 0.0:
        noise_rng = rng if rng is not None else np.random.default_rng(0)
        p_true = p_true + tracker_noise_m * noise_rng.standard_normal(p_true.shape)
    rep_T = arm.nominal.fk(q_rep)
    raw = np.linalg.norm(rep_T[:, :3, :3] @ point + rep_T[:, :3, 3] - p_true, axis=1)

    r0, t0 = _kabsch(rep_T[:, :3, :3] @ point + rep_T[:, :3, 3], p_true)
    x0 = np.concatenate([Rotation.from_matrix(r0).as_rotvec(), t0, point])

    def residual(x: Array) -> Array:
        r = Rotation.from_rotvec(x[:3]).as_matrix()
        p_rep = rep_T[:, :3, :3] @ x[6:9] + rep_T[:, :3, 3]
        return ((p_rep @ r.T + x[3:6]) - p_true).ravel()

    sol = least_squares(residual, x0, method="lm", x_scale="jac")
    d = np.linalg.norm(sol.fun.reshape(-1, 3), axis=1) * 1e3
    # orientation: the same base rotation and the best constant tool-side rotation (SVD of the sum)
    r_fit = Rotation.from_rotvec(sol.x[:3]).as_matrix()
    r_rep = np.einsum("ij,njk->nik", r_fit, rep_T[:, :3, :3])
    u_, _, vt_ = np.linalg.svd(np.einsum("nji,njk->ik", r_rep, true_T[:, :3, :3]))
    r_tool = u_ @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u_ @ vt_))]) @ vt_
    r_err = np.einsum("nij,jk,nlk->nil", r_rep, r_tool, true_T[:, :3, :3])
    angle = np.degrees(Rotation.from_matrix(r_err).magnitude())
    return {
        "n_poses": len(d),
        "mean_mm": float(d.mean()),
        "median_mm": float(np.median(d)),
        "p95_mm": float(np.percentile(d, 95)),
        "max_mm": float(d.max()),
        "rms_mm": float(np.sqrt(np.mean(d**2))),
        "raw_mean_mm": float(raw.mean() * 1e3),
        "raw_max_mm": float(raw.max() * 1e3),
        "angle_mean_deg": float(angle.mean()),
        "fitted_point_m": sol.x[6:9].tolist(),
        "trajectory_s": float(t[-1]),
    }
