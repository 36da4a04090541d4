"""The twin's error profiles: how what a dVRK reports differs from what it does, in one file.

A twin kinder than a real dVRK flatters every figure measured on it, so the default profile,
``realistic``, carries every error source a dVRK lab meets, with magnitudes from published dVRK
measurements where one exists (``shared/reference/dvrk-errors.md`` gathers them; the citations
below are from it). Where no dVRK figure was found the magnitude is marked **unverified** and
chosen conservatively. Every random parameter is drawn per seed (a seed is one physical robot) or
per setup (what changes when the setup joints are moved).

Profiles (:data:`PROFILES`, :meth:`ErrorModel.profile`):

``none``
    Reported equals true, video has no latency, touches land exactly: for tests of the algebra.
``rigid``
    What the twin had before: setup-joint offsets (a rigid error per arm, which the paper's rigid
    ``T_cor`` removes), gravity sag of the shaft, wrist cable stretch, joint noise.
``realistic`` (the default of every twin command)
    ``rigid`` plus the errors no rigid correction removes, video latency and operator touch error.

The sources, with the parameter names of :class:`ErrorModel`:

1. **Setup-joint potentiometers** (``suj_*``): a fixed offset on every active setup joint, drawn
   per setup and seed until the reported ECM-to-PSM error is 10 to 50 mm ("usually reported within
   50 mm cube", dVRK docs ``calibration/Classic/suj.rst``; "within 5 cm cube", dvrk_camera_registration).
2. **PSM joint calibration** (``psm_offset_std``, ``psm_scale_std``): offsets and scale errors of the
   outer yaw, outer pitch and insertion joints, drawn per robot (seed). Insertion offset: "often
   5-10 mm" uncalibrated, a calibrated PSM keeps RMSE 1.86 mm and a 4 mm offset adds > 45 %
   (dVRK docs ``pots-depth.rst``): std 2.5 mm, a robot whose depth calibration is a few months old.
   Yaw and pitch: not quantified in the docs ("make the frame rock about the RCM"): std 0.25 deg
   (**unverified**, a quarter of the wrist's first-pass potentiometer corrections,
   ``potentiometers.rst``). Scales: **unverified** (no dVRK figure), 0.5 % and 1 %.
3. **ECM joint calibration** (``ecm_offset_std``): the same mechanism on the ECM ("no physical
   marker" for joint 3's zero, sawIntuitiveResearchKit PR #77); magnitude **unverified**: 0.1 deg
   and 1 mm.
4. **Wrist cable stretch** (``cable_gain``, ``cable_bias_rad``): reported wrist pitch and yaw are
   ``true * (1 + gain) + bias``; first-pass potentiometer corrections of -1.48 to +0.07 deg
   (``potentiometers.rst``).
5. **Backlash and cable hysteresis** (``backlash_outer_rad``, ``backlash_wrist_rad``): the reported
   joint (the motor) leads the true one (the link) by half the dead band in the direction of the
   last motion; after a reversal the link waits while the motor crosses the band
   (:func:`backlash_lead`). Whole-PSM tracking error
   "2.96 mm, 0.65 mm with compensation" (Hwang et al., RA-L 2020) bounds it; half-widths 0.15 deg
   (outer, capstan drives) and 1.2 deg (wrist cables) are chosen inside that bound (**unverified**
   split).
6. **Shaft deflection** (``compliance_per_m``): the shaft sags under gravity, growing with the square
   of its length beyond the RCM (0.5 to 2 mm over the tasks' workspace). No dVRK figure was found
   (**unverified**); Barragan's ComplianceProject loads the tool with 50-300 g for this reason.
7. **RCM** (``rcm_wobble_m``): the mechanical pivot is not where the kinematics put it and moves a
   little with the outer joints (a parallelogram is never perfect): per radian of yaw and pitch,
   a drawn 3x2 matrix of std ``rcm_wobble_m`` (**unverified**; RCM-to-incision misalignment of
   4.2 +- 2.1 mm is estimated in Yang et al. 2025, not the mechanism's own).
8. **Joint noise** (``joint_noise_*``, ``jaw_noise_rad``): white noise on every reported joint.
9. **Timing** (``latency_ns``, ``video_latency_ns``, ``video_jitter_ns``): the kinematics sample
   stamped ``t`` shows the robot at ``t - latency_ns``; the video frame stamped ``t`` shows the scene
   at ``t - video_latency_ns - jitter`` (uniform in ``[0, video_jitter_ns]``). The da Vinci S's video
   path takes 62 ms photon to photon and 147 ms through CPU memory (Kibsgaard and Kraus, GRAPP
   2017); a dVRK capture card's stamp is taken after exposure and readout: 45 +- 10 ms here.
10. **Operator touch** (``touch_error_m``, ``touch_press_m``): the tip lands off each fiducial by a
    normal error of ``touch_error_m`` per tangential axis (kept within 1.2 mm) and presses into the
    pad by 0.1 to ``touch_press_m`` (contact compliance). Touch digitisation on a da Vinci Xi:
    RMS TRE 2.53 mm (J Endourol 2020); a careful dry-lab operator aiming at a printed cross does
    better: 0.45 mm per axis (**unverified** for the dVRK).

11. **The task as built** (``marker_placement_m``, ``marker_rotation_rad``, ``marker_scale_std``,
    ``fiducial_placement_m``): the markers are printed and glued on by hand and the fiducials are
    3D-printed, so neither sits exactly where the task file says: per marker an in-plane shift
    (0.3 mm per axis) and a turn (0.5 deg) about its normal, one print scale for all of them (a
    printer's 0.3 %), per fiducial 0.2 mm (an FDM printer's tolerance). Drawn per robot seed (one
    lab's build); the pipeline only ever sees the task file. **Unverified** (no dvrk figure):
    a careful build.

Errors the twin does not model: temperature drift, tool-to-tool variation of the wrist, load
from tissue (dry-lab tasks have none), the ECM's own shaft deflection.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields, replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dvstear.errors import DvstearError
from dvstear.kinematics.arms import PSMKinematics
from dvstear.kinematics.compliance import compliance_transform, sagged_pose
from dvstear.kinematics.correction import play_operator
from dvstear.tasks.definition import Marker, TaskDefinition

Array = NDArray[np.float64]

__all__ = [
    "PROFILES",
    "SCALE_CENTRE",
    "SOURCES",
    "ErrorModel",
    "RobotErrors",
    "backlash_lead",
    "built_task",
    "compliance_transform",
    "draw_robot_errors",
    "play_operator",
    "reported_psm_joints",
    "true_tool_pose",
]

#: where the joint scale errors of a PSM's yaw, pitch and insertion are zero (rad, rad, m)
SCALE_CENTRE = np.array([0.0, 0.0, 0.12])

PROFILES = ("none", "rigid", "realistic")

#: the error sources of the realistic profile, by the names an ablation uses, with the
#: :class:`ErrorModel` fields each one sets (the numbered list of the module docstring)
SOURCES: dict[str, tuple[str, ...]] = {
    "setup-joints": ("suj_revolute_std_rad", "suj_prismatic_std_m", "suj_error_range_m"),  # 1
    "joint-calibration": ("psm_offset_std", "psm_scale_std"),  # 2
    "ecm-calibration": ("ecm_offset_std",),  # 3
    "cable-stretch": ("cable_gain", "cable_bias_rad"),  # 4
    "backlash": ("backlash_outer_rad", "backlash_wrist_rad"),  # 5
    "tracking-lag": ("tracking_lag_s",),  # 5 (the links trailing their motors)
    "shaft-sag": ("compliance_per_m",),  # 6
    "rcm": ("rcm_wobble_m",),  # 7
    "instrument": ("shaft_runout_m", "tip_offset_std_m"),  # 7 (a bent shaft, the control point)
    "joint-noise": ("joint_noise_rad", "joint_noise_m", "jaw_noise_rad"),  # 8
    "video-latency": ("video_latency_ns", "video_jitter_ns"),  # 9
    "touch": ("touch_error_m", "touch_press_m"),  # 10
    "task-build": ("marker_placement_m", "marker_rotation_rad", "marker_scale_std", "fiducial_placement_m"),  # 11
}


@dataclass(frozen=True)
class ErrorModel:
    """Magnitudes of the twin's error sources (metres, radians, nanoseconds); see the module docstring."""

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
    # --- what a rigid correction cannot remove (0 in the rigid profile) ---
    #: outer yaw (rad), outer pitch (rad), insertion (m), roll, wrist pitch, wrist yaw (rad)
    psm_offset_std: tuple[float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    #: outer yaw, outer pitch, insertion (fractions)
    psm_scale_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: ECM yaw, pitch (rad), insertion (m), roll (rad)
    ecm_offset_std: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    backlash_outer_rad: float = 0.0
    backlash_wrist_rad: float = 0.0
    #: the links trail their motors (cable elasticity against friction): reported = true + lag * velocity
    tracking_lag_s: float = 0.0
    rcm_wobble_m: float = 0.0
    #: a bent shaft: the tip runs out by this radius about the roll axis (direction drawn per robot)
    shaft_runout_m: float = 0.0
    #: the instrument's control point is not where its tool file says (per axis, drawn per robot)
    tip_offset_std_m: float = 0.0
    #: the operator's wrist at each touch: tilt (rad, at most) and roll (rad, at most) of the tool
    touch_tilt_rad: float = 0.0
    touch_roll_rad: float = 0.0
    video_latency_ns: int = 0
    video_jitter_ns: int = 0
    touch_error_m: float = 0.0
    touch_press_m: float = 0.0
    #: the task as built (11): marker shift per in-plane axis (m), turn (rad), print scale (fraction),
    #: fiducial shift per axis (m)
    marker_placement_m: float = 0.0
    marker_rotation_rad: float = 0.0
    marker_scale_std: float = 0.0
    fiducial_placement_m: float = 0.0
    #: per robot and arm, the level of the non-rigid errors (2, 5, 7 and the runout) is set so that
    #: the tracker-study protocol on the twin (``sim.stats.rigid_fit_residual``) gives a mean drawn
    #: in this range (mm); None: the magnitudes as given
    nonrigid_mm_range: tuple[float, float] | None = None
    #: the profile this came from ("custom" when edited)
    name: str = "rigid"
    #: the profile whose robot draw (and per-PSM level) this one keeps: an ablation switches error
    #: sources off on the very robot the full profile draws (None: its own draw)
    draw_profile: str | None = None

    @classmethod
    def perfect(cls) -> ErrorModel:
        """No error at all: reported equals true (for tests of the pipeline's algebra)."""
        return cls.profile("none")

    @classmethod
    def profile(cls, name: str) -> ErrorModel:
        """``none``, ``rigid`` or ``realistic`` (see the module docstring), or an ablation of the
        realistic profile: ``only:SOURCE`` (that source alone, every other one off) or
        ``without:SOURCE`` (every source but that one), SOURCE one of :data:`SOURCES`; the robot is
        the one the realistic profile draws for the same seed, its errors switched off or kept."""
        if ":" in name:
            return cls.ablated(name)
        if name == "none":
            return cls(0.0, 0.0, (0.0, np.inf), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, name="none")
        if name == "rigid":
            return cls(name="rigid")
        if name == "realistic":
            return cls(
                compliance_per_m=0.10,
                psm_offset_std=(np.deg2rad(0.25), np.deg2rad(0.25), 0.0025, *np.deg2rad([0.5, 1.0, 1.0])),
                psm_scale_std=(0.03, 0.03, 0.02),
                ecm_offset_std=(np.deg2rad(0.1), np.deg2rad(0.1), 0.001, np.deg2rad(0.1)),
                backlash_outer_rad=np.deg2rad(0.3),
                backlash_wrist_rad=np.deg2rad(1.5),
                tracking_lag_s=0.02,
                rcm_wobble_m=0.002,
                shaft_runout_m=0.0005,
                tip_offset_std_m=0.0005,
                video_latency_ns=45_000_000,
                video_jitter_ns=20_000_000,
                touch_error_m=0.00045,
                touch_press_m=0.0005,
                touch_tilt_rad=np.deg2rad(10.0),
                touch_roll_rad=np.deg2rad(30.0),
                marker_placement_m=0.0003,
                marker_rotation_rad=np.deg2rad(0.5),
                marker_scale_std=0.003,
                fiducial_placement_m=0.0002,
                nonrigid_mm_range=(1.7, 2.4),
                name="realistic",
            )
        raise DvstearError(f'unknown error profile "{name}" (known: {", ".join(PROFILES)})')

    @classmethod
    def ablated(cls, name: str) -> ErrorModel:
        """``only:SOURCE`` or ``without:SOURCE`` (see :meth:`profile`)."""
        mode, _, source = name.partition(":")
        if mode not in ("only", "without") or source not in SOURCES:
            raise DvstearError(
                f'unknown error profile "{name}" (known: {", ".join(PROFILES)}, only:SOURCE, without:SOURCE '
                f"with SOURCE one of {', '.join(SOURCES)})"
            )
        full = cls.profile("realistic")
        off = cls.profile("none")
        keep = set(SOURCES[source]) if mode == "only" else {f for k, v in SOURCES.items() if k != source for f in v}
        changes = {f: getattr(full if f in keep else off, f) for fs in SOURCES.values() for f in fs}
        return replace(full, **changes, name=name, draw_profile="realistic")

    def with_(self, **changes: object) -> ErrorModel:
        """A copy with some magnitudes changed (named ``custom``), e.g. for an ablation."""
        return replace(self, **changes, name="custom")  # type: ignore[arg-type]

    def describe(self) -> dict[str, object]:
        """The magnitudes, JSON-ready (for reports and recording metadata)."""
        out: dict[str, object] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = [float(x) for x in v] if isinstance(v, tuple) else v
        if out["suj_error_range_m"] == [0.0, float("inf")]:
            out["suj_error_range_m"] = None  # (JSON has no infinity)
        return out


@dataclass(frozen=True)
class RobotErrors:
    """The calibration errors of one physical robot (drawn once per seed from an :class:`ErrorModel`)."""

    #: per PSM: offsets of the six joints (rad, insertion m) and scales of the first three
    psm_offset: dict[str, Array]
    psm_scale: dict[str, Array]
    #: per PSM: (3, 2) pivot displacement (m) per radian of outer yaw and pitch, in the RCM frame
    rcm_wobble: dict[str, Array]
    ecm_offset: Array
    #: per PSM: direction (rad) of the bent shaft's runout in the plane across the shaft, after roll
    runout_angle: dict[str, float]
    #: per PSM: the control point's offset in the tool frame (m)
    tip_offset: dict[str, Array] = field(default_factory=dict)
    #: per PSM: the factor applied to every non-rigid magnitude of the model (1: as given); the
    #: offsets, scales and wobble above include it, backlash, tracking lag and runout are multiplied by it
    level: dict[str, float] = field(default_factory=dict)

    def scaled(self, level: dict[str, float]) -> RobotErrors:
        """The same robot with the non-rigid errors of each PSM multiplied by ``level[psm]``."""
        return RobotErrors(
            {p: v * level[p] for p, v in self.psm_offset.items()},
            {p: v * level[p] for p, v in self.psm_scale.items()},
            {p: v * level[p] for p, v in self.rcm_wobble.items()},
            self.ecm_offset,
            self.runout_angle,
            {p: v * level[p] for p, v in self.tip_offset.items()},
            {p: self.level.get(p, 1.0) * level[p] for p in self.psm_offset},
        )


def draw_robot_errors(model: ErrorModel, rng: np.random.Generator, psms: tuple[str, ...]) -> RobotErrors:
    """Draw a robot's joint calibration errors: each of magnitude 0.6 to 1.4 times its ``*_std``, of random sign.

    (Not a normal draw: one seed with every error near zero would be a kind robot, and figures
    over a few seeds would swing with the luck of the draw.)
    """

    def normal(std: Array) -> Array:
        return rng.choice([-1.0, 1.0], std.shape) * rng.uniform(0.6, 1.4, std.shape) * std

    off = {p: normal(np.asarray(model.psm_offset_std, dtype=np.float64)) for p in psms}
    scale = {p: normal(np.asarray(model.psm_scale_std, dtype=np.float64)) for p in psms}
    wobble = {p: normal(np.full((3, 2), model.rcm_wobble_m)) for p in psms}
    ecm = normal(np.asarray(model.ecm_offset_std, dtype=np.float64))
    runout = {p: float(rng.uniform(0.0, 2.0 * np.pi)) for p in psms}
    tip = {p: normal(np.full(3, model.tip_offset_std_m)) for p in psms}
    return RobotErrors(off, scale, wobble, ecm, runout, tip, dict.fromkeys(psms, 1.0))


def built_task(task: TaskDefinition, model: ErrorModel, rng: np.random.Generator) -> TaskDefinition:
    """The task as it stands on the table (error model 11): markers and fiducials off the task file's
    positions by the build's tolerances. The task frame stays the file's (the wire and the board
    define it); the same ``rng`` state gives the same build."""
    if not (
        model.marker_placement_m or model.marker_rotation_rad or model.marker_scale_std or model.fiducial_placement_m
    ):
        return task
    scale = 1.0 + float(rng.normal(0.0, model.marker_scale_std))
    markers = {}
    for mid in sorted(task.markers):
        m = task.markers[mid]
        c = m.corners_s
        centre = c.mean(axis=0)
        n = m.normal_s
        u = c[1] - c[0]
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        shift = rng.normal(0.0, model.marker_placement_m, 2)
        turn = float(rng.normal(0.0, model.marker_rotation_rad))
        R = Rotation.from_rotvec(turn * n).as_matrix()
        corners = centre + scale * (c - centre) @ R.T + shift[0] * u + shift[1] * v
        markers[mid] = Marker(m.id, corners)
    fiducials = {}
    for name in sorted(task.fiducials):
        p = np.asarray(task.fiducials[name], dtype=np.float64)
        d = rng.normal(0.0, model.fiducial_placement_m, 3)
        corner = [
            (mid, k) for mid, m in task.markers.items() for k in range(4) if np.linalg.norm(m.corners_s[k] - p) < 1e-9
        ]
        if corner:  # a marker's corner (the paper's fiducials) is where that marker was glued
            mid, k = corner[0]
            fiducials[name] = markers[mid].corners_s[k].copy()
            continue
        d[2] = 0.0  # in the board's plane
        fiducials[name] = p + d
    return dataclasses.replace(task, markers=markers, fiducials=fiducials)


def true_tool_pose(
    psm: PSMKinematics, q: Array, gravity_rcm: Array, model: ErrorModel, errs: RobotErrors, arm: str
) -> Array:
    """Where the tool really is (RCM frame) at true joints ``q``: sag (6), the pivot's wobble (7),
    the bent shaft's runout and the control point's offset."""
    out, frames = sagged_pose(psm, q, gravity_rcm, model.compliance_per_m)
    wobble = errs.rcm_wobble[arm]
    runout = model.shaft_runout_m * errs.level.get(arm, 1.0)
    tip = errs.tip_offset.get(arm)
    if wobble.any() or runout > 0.0 or (tip is not None and tip.any()):
        out = out.copy()
        out[:3, 3] += wobble @ q[:2]
        phi = errs.runout_angle[arm]
        out[:3, 3] += runout * (np.cos(phi) * frames[3][:3, 0] + np.sin(phi) * frames[3][:3, 1])
        if tip is not None:
            out[:3, 3] += out[:3, :3] @ tip
    return out


def reported_psm_joints(
    q: Array, velocity: Array, lead: Array, model: ErrorModel, errs: RobotErrors, arm: str
) -> Array:
    """What the console reports for true joints ``q`` (noise aside): backlash ``lead`` (5), the
    links' lag behind their motors (``velocity``), scales and offsets (2), wrist cable stretch (4)."""
    q_rep = np.asarray(q, dtype=np.float64) + lead
    if model.tracking_lag_s > 0.0:
        q_rep[:3] += model.tracking_lag_s * errs.level.get(arm, 1.0) * velocity[:3]
    # scale errors about where the potentiometers were calibrated (outer joints at zero, 12 cm in)
    q_rep[:3] += errs.psm_scale[arm] * (q_rep[:3] - SCALE_CENTRE)
    q_rep += errs.psm_offset[arm]
    q_rep[4:6] = q_rep[4:6] * (1.0 + model.cable_gain) + model.cable_bias_rad
    return q_rep


#: how much faster the motor crosses the dead band than the link moves meanwhile (error model 5)
BACKLASH_CROSSING = 20.0


def backlash_lead(q: Array, model: ErrorModel, level: float = 1.0) -> Array:
    """(N, 6) backlash leads along a true joint trajectory ``q`` (N, 6) sampled densely in time:
    how far the motor (what the console reports) is ahead of the link (error model 5).

    A dead band: the link stays where it is while the motor crosses the gap after a reversal, then
    is pushed along half the band behind it (the classic backlash model: the load is still while the
    motor traverses the gap; Nordin and Gutman, Automatica 2002). So the link is the play operator's
    follower of the motor, which is what the correction runs on the reported joints. The twin plans
    the links (where the tools really go), so it needs the motor from the link: the lead swings
    across the band while the link moves ``1/BACKLASH_CROSSING`` of its width (a link that stood
    exactly still would need the motor to jump); the link then follows the motor to within that.
    """
    lead = np.zeros_like(q)
    c = BACKLASH_CROSSING
    lead[:, :2] = c * play_operator(q[:, :2], model.backlash_outer_rad * level / c)
    lead[:, 4:6] = c * play_operator(q[:, 4:6], model.backlash_wrist_rad * level / c)
    return lead
