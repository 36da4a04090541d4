"""The twin's error profiles: how what a dVRK reports differs from what it does.

A twin kinder than a real dVRK flatters every figure measured on it, and a twin built from the
method's own model flatters the method. So the robot's mechanics (geometry, joint sensing,
transmissions, hysteresis, compliance, the RCM mechanism, the instruments, the setup joints) live
in :mod:`dvstear.sim.physics`, written from the mechanism and published measurements by an
author who never read the corrections; no correction or estimator imports from it and it imports
none (``tests/sim/test_import_graph.py``). This module names the profiles and adds what is not the
robot's mechanics: the sensors' noise, the timing of kinematics and video, the operator's touches,
and the task as built.

Profiles (:data:`PROFILES`, :meth:`ErrorModel.profile`):

``none``
    Reported equals true, video has no latency, touches land exactly: for tests of the algebra.
``rigid``
    The setup joints' per-session errors (a rigid error per arm, which the paper's ``c_T_ck``
    removes) and joint noise.
``realistic`` (the default of every twin command)
    Every source of :mod:`dvstear.sim.physics`, video latency, a careful operator's touches and the
    task as built.
``hurried``
    ``realistic`` with a hurried operator's touches.

Ablations: ``only:SOURCE`` and ``without:SOURCE``, SOURCE one of :data:`SOURCES` (the physics'
sources and this module's): the same robot as ``realistic`` draws for the seed, with sources off.

This module's sources, with the :class:`ErrorModel` fields each sets:

1. **Joint noise** (``joint_noise_rad``, ``joint_noise_m``, ``jaw_noise_rad``): white noise on every
   reported joint (encoder quantisation and electrical noise: 1e-4 rad, 20 um; **unverified**).
2. **Timing** (``latency_ns``, ``video_latency_ns``, ``video_jitter_ns``): the kinematics sample
   stamped ``t`` shows the robot at ``t - latency_ns``; the video frame stamped ``t`` shows the scene
   at ``t - video_latency_ns - jitter`` (uniform in ``[0, video_jitter_ns]``). The da Vinci S's video
   path takes 62 ms photon to photon and 147 ms through CPU memory (Kibsgaard and Kraus, GRAPP
   2017); a dVRK capture card's stamp is taken after exposure and readout: 45 ms + up to 20 ms.
3. **Operator touch** (``touch_error_m``, ``touch_press_m``, ``touch_tilt_rad``, ``touch_roll_rad``):
   the tip lands off each fiducial by a normal error of ``touch_error_m`` per tangential axis
   (kept within 3 sigma: a touch further off is seen and made again) and presses into the pad by
   0.1 mm to ``touch_press_m``; the wrist tilts and rolls within the given bounds. The paper's
   Table IV (0.55 +- 0.62 mm held out, touch error included) bounds a careful operator: 0.3 mm per
   axis, 0.4 mm of press. A hurried one: 0.9 mm per axis, 1.0 mm of press, more tilt and roll; on
   a da Vinci Xi touch digitisation gives RMS TRE 2.53 mm (J Endourol 2020). Both **unverified**
   for the dVRK.
4. **The task as built** (``marker_placement_m``, ``marker_rotation_rad``, ``marker_scale_std``,
   ``fiducial_placement_m``): markers printed and glued by hand, fiducials 3D-printed: per marker
   an in-plane shift (0.3 mm per axis) and a turn (0.5 deg) about its normal, one print scale for
   all (a printer's 0.3 %), per fiducial 0.2 mm (an FDM printer's tolerance). Drawn per robot seed
   (one lab's build); the pipeline only ever sees the task file. **Unverified**.

5. **The endoscope's optics per session** (``focus_drift_rel``, ``principal_drift_px``,
   ``stereo_drift_rad``, ``stereo_drift_m``): a calibration holds for the optics it was made with,
   and an endoscope's focus (and the zoom of those that have one) is turned between sessions, which
   changes the effective focal length and moves the principal point; the stereo pair's mount
   settles. Per session (robot, setup, seed) a normal draw of 0.5 % of the focal lengths, 1 px of
   the principal points (at 1920x1080), 0.006 deg and 10 um of the right camera against the left.
   **Unverified** (no dVRK figure): a fixed-focus scope would have less, a refocused one more.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.spatial.transform import Rotation

from dvstear.errors import DvstearError
from dvstear.sim.physics import SOURCES as PHYSICS_SOURCES
from dvstear.sim.physics import Magnitudes
from dvstear.tasks.definition import Marker, TaskDefinition

__all__ = ["PROFILES", "SOURCES", "ErrorModel", "built_task", "session_optics"]

PROFILES = ("none", "rigid", "realistic", "hurried")

#: this module's sources (the numbered list above) and the :class:`ErrorModel` fields each sets
OWN_SOURCES: dict[str, tuple[str, ...]] = {
    "joint-noise": ("joint_noise_rad", "joint_noise_m", "jaw_noise_rad"),  # 1
    "video-latency": ("video_latency_ns", "video_jitter_ns"),  # 2
    "touch": ("touch_error_m", "touch_press_m", "touch_tilt_rad", "touch_roll_rad"),  # 3
    "task-build": ("marker_placement_m", "marker_rotation_rad", "marker_scale_std", "fiducial_placement_m"),  # 4
    "endoscope": ("focus_drift_rel", "principal_drift_px", "stereo_drift_rad", "stereo_drift_m"),  # 5
}
#: every error source by the name an ablation uses: the robot's physics (:data:`dvstear.sim.physics.SOURCES`)
#: and this module's; the value names what it sets (physics fields or this module's)
SOURCES: dict[str, tuple[str, ...]] = {**PHYSICS_SOURCES, **OWN_SOURCES}


@dataclass(frozen=True)
class ErrorModel:
    """Magnitudes of the twin's non-mechanical error sources (metres, radians, nanoseconds) and the
    name of the robot physics' profile (:class:`dvstear.sim.physics.Magnitudes`)."""

    physics: str = "rigid"
    joint_noise_rad: float = 1e-4
    joint_noise_m: float = 2e-5
    jaw_noise_rad: float = 1e-3
    latency_ns: int = 0
    video_latency_ns: int = 0
    video_jitter_ns: int = 0
    touch_error_m: float = 0.0
    touch_press_m: float = 0.0
    touch_tilt_rad: float = 0.0
    touch_roll_rad: float = 0.0
    marker_placement_m: float = 0.0
    marker_rotation_rad: float = 0.0
    marker_scale_std: float = 0.0
    fiducial_placement_m: float = 0.0
    focus_drift_rel: float = 0.0
    principal_drift_px: float = 0.0
    stereo_drift_rad: float = 0.0
    stereo_drift_m: float = 0.0
    #: the profile this came from ("custom" when edited)
    name: str = "rigid"

    @property
    def magnitudes(self) -> Magnitudes:
        """The robot's mechanics for this profile."""
        return Magnitudes.profile(self.physics)

    @classmethod
    def perfect(cls) -> ErrorModel:
        """No error at all: reported equals true (for tests of the pipeline's algebra)."""
        return cls.profile("none")

    @classmethod
    def profile(cls, name: str) -> ErrorModel:
        """``none``, ``rigid``, ``realistic`` or ``hurried`` (see the module docstring), or an
        ablation of the realistic profile: ``only:SOURCE`` or ``without:SOURCE``."""
        if ":" in name:
            return cls.ablated(name)
        if name == "none":
            return cls("none", 0.0, 0.0, 0.0, name="none")
        if name == "rigid":
            return cls(name="rigid")
        if name == "realistic":
            return cls(
                physics="realistic",
                video_latency_ns=45_000_000,
                video_jitter_ns=20_000_000,
                touch_error_m=0.0003,
                touch_press_m=0.0004,
                touch_tilt_rad=float(np.deg2rad(10.0)),
                touch_roll_rad=float(np.deg2rad(30.0)),
                marker_placement_m=0.0003,
                marker_rotation_rad=float(np.deg2rad(0.5)),
                marker_scale_std=0.003,
                fiducial_placement_m=0.0002,
                focus_drift_rel=0.005,
                principal_drift_px=1.0,
                stereo_drift_rad=1e-4,
                stereo_drift_m=1e-5,
                name="realistic",
            )
        if name == "hurried":
            return replace(
                cls.profile("realistic"),
                touch_error_m=0.0009,
                touch_press_m=0.001,
                touch_tilt_rad=float(np.deg2rad(20.0)),
                touch_roll_rad=float(np.deg2rad(45.0)),
                name="hurried",
            )
        raise DvstearError(
            f'unknown error profile "{name}" (known: {", ".join(PROFILES)}, only:SOURCE, without:SOURCE)'
        )

    @classmethod
    def ablated(cls, name: str) -> ErrorModel:
        """``only:SOURCE`` or ``without:SOURCE`` (see :meth:`profile`)."""
        mode, _, source = name.partition(":")
        if mode not in ("only", "without") or source not in SOURCES:
            raise DvstearError(
                f'unknown error profile "{name}" (known: {", ".join(PROFILES)}, only:SOURCE, without:SOURCE '
                f"with SOURCE one of {', '.join(SOURCES)})"
            )
        full, off = cls.profile("realistic"), cls.profile("none")
        own = {f for fs in OWN_SOURCES.values() for f in fs}
        if mode == "only":
            keep = set(OWN_SOURCES.get(source, ()))
            phys = name if source in PHYSICS_SOURCES else "none"
        else:
            keep = own - set(OWN_SOURCES.get(source, ()))
            phys = name if source in PHYSICS_SOURCES else "realistic"
        changes = {f: getattr(full if f in keep else off, f) for f in own}
        return replace(full, **changes, physics=phys, name=name)

    def with_(self, **changes: object) -> ErrorModel:
        """A copy with some magnitudes changed (named ``custom``)."""
        return replace(self, **changes, name="custom")  # type: ignore[arg-type]

    def describe(self) -> dict[str, object]:
        """The magnitudes, JSON-ready (for reports and recording metadata), the physics' included."""
        out: dict[str, object] = {f.name: getattr(self, f.name) for f in fields(self)}
        out["physics_magnitudes"] = {k: v["value"] for k, v in self.magnitudes.describe()["fields"].items()}
        return out


def built_task(task: TaskDefinition, model: ErrorModel, rng: np.random.Generator) -> TaskDefinition:
    """The task as it stands on the table (source 4): markers and fiducials off the task file's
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


def session_optics(model: ErrorModel, rng: np.random.Generator) -> dict[str, object]:
    """This session's endoscope optics against the nominal ones (source 5), as
    :class:`~dvstear.sim.endoscope.EndoscopeConfig` fields; every number is drawn whatever the
    magnitudes (an ablation keeps the session's draw)."""
    z = rng.normal(size=9)
    return {
        "focus_scale": float(model.focus_drift_rel * z[0]),
        "principal_shift_px": (float(model.principal_drift_px * z[1]), float(model.principal_drift_px * z[2])),
        "stereo_rotvec": tuple(float(v) for v in model.stereo_drift_rad * z[3:6]),
        "stereo_shift_m": tuple(float(v) for v in model.stereo_drift_m * z[6:9]),
    }
