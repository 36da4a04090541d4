"""A PSM's pose-dependent kinematic correction: the joints it really has, and its shaft's sag.

A dVRK's reported kinematics go wrong in joint space first (potentiometer offsets, scale errors of
the outer yaw, pitch and insertion, the shaft bending under its own weight): Barragan et al. (2024)
bring their simulated dVRK from 5.0 to 1.3 mm of the real one with joint-space corrections alone,
and the dVRK's own depth calibration is an insertion offset. This model is that, the least a
kinematic calibration estimates:

    q_true[:3] = centre + (q_reported[:3] - offset - centre) / (1 + scale)      (yaw, pitch, insertion)
    rcm_T_tool = sag(fk(q_true), k), moved by d in its own frame                 (cantilever; control point)

``d`` is where the instrument's control point really is against its tool file (wear, tolerances,
a shaft that is not straight): with touches at several orientations it is seen, at one it is not.

Backlash: the outer yaw and pitch are cable and capstan drives, the wrist's pitch and yaw are
cables, and the motors' encoders lead the links by half the dead band in the direction of the last
motion. The play operator run on the reported joints (:class:`BacklashTracker`, with the fitted
half-widths of the outer and the wrist joints) gives that lead, which the correction subtracts:

    q_true[:2]  -= lead(history of q_reported[:2],  backlash)
    q_true[4:6] -= lead(history of q_reported[4:6], wrist_backlash)

The pivot: a parallelogram is never perfect, so the mechanical RCM moves a little with the outer
joints. To first order the tool is displaced in the RCM frame by ``W @ q_true[:2]`` (``wobble``,
a 3x2 matrix, metres per radian of yaw and pitch), which no joint offset represents (an offset of
yaw turns the shaft about the pivot: its displacement grows with insertion, the pivot's does not).

Where it holds: a model this flexible, fitted on touches over one region, can be worse than the
rigid correction elsewhere (measured on a real PSM: fitted on the first half of a tracked
trajectory, 4.52 mm on the second against the rigid 2.41 mm). So a correction carries its
:class:`Support` (the touched tool positions in the RCM frame, as a box along their principal
axes) and the rigid correction's equivalent in its own frame (``rigid_rcm``); beyond the box and a
margin it fades to the rigid correction over :data:`SUPPORT_FADE_M`, and far from the touches it
is the rigid one.

``centre`` is where a scale error does nothing (the outer joints at 0, 12 cm of insertion, the
middle of the workspace; any other centre is the same model with another offset). The rigid rest
(setup joints, hand-eye) stays in the paper's ``c_T_ck``. What it cannot represent (the links' lag,
the wrist's offsets, a bent shaft) is what it leaves.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from dvstear.geometry.transforms import invert
from dvstear.kinematics.arms import PSMKinematics
from dvstear.kinematics.compliance import sagged_pose_many

Array = NDArray[np.float64]

__all__ = [
    "BACKLASH_JOINTS",
    "CENTRE",
    "GRAVITY_CART",
    "SUPPORT_FADE_M",
    "SUPPORT_MARGIN_M",
    "TOUCH_ROLL_SPREAD_RAD",
    "BacklashTracker",
    "JointCorrection",
    "Support",
    "play_operator",
    "touch_rolls",
]

#: where the scale errors vanish: outer yaw (rad), outer pitch (rad), insertion (m)
CENTRE = np.array([0.0, 0.0, 0.12])
#: gravity in the patient cart's frame (its base stands level)
GRAVITY_CART = np.array([0.0, 0.0, -1.0])


def play_operator(x: ArrayLike, half_width: ArrayLike) -> Array:
    """Backlash: the lead of the driving side over ``x`` (N, J) for dead bands of ``half_width`` (J,).

    The classic play (hysteresis) operator: the follower stays put until the driver has crossed
    the dead band, so the lead is +half_width while moving up, -half_width while moving down, and
    keeps its last value while still: ``f_k = clip(f_(k-1), x_k - b, x_k + b)`` from ``f = x_0``.

    A sequential recurrence, computed as a prefix scan (no library routine does it): clamping to
    one interval and then another is clamping to a third one, so the clamps of samples 0..k
    compose, a doubling step at a time (log2 N numpy passes), into one interval per sample, and
    ``f_k`` is ``x_0`` clamped to it. Every value is a selection among the inputs (no arithmetic
    but ``x_k -+ b``), so this equals the sample-by-sample loop exactly.
    """
    xs = np.asarray(x, dtype=np.float64)
    out = np.zeros_like(xs)
    b = np.broadcast_to(np.asarray(half_width, dtype=np.float64), xs.shape[1:])
    if xs.shape[0] == 0 or not np.any(b > 0):
        return out
    lo, hi = xs - b, xs + b  # sample k's clamp; then, after each pass, that of samples k-2d+1..k
    d = 1
    while d < xs.shape[0]:
        # the earlier block's clamp [lo, hi][k - d] followed by the later one's [lo, hi][k]
        new_lo = np.clip(lo[:-d], lo[d:], hi[d:])
        new_hi = np.clip(hi[:-d], lo[d:], hi[d:])
        lo[d:], hi[d:] = new_lo, new_hi
        d *= 2
    return xs - np.clip(xs[0], lo, hi)


#: the roll range the API-correction protocol asks of the touches: +-150 deg from the usual grip
#: (a PSM's roll spans +-260 deg)
TOUCH_ROLL_SPREAD_RAD = float(np.deg2rad(150.0))
#: the joints with backlash, in :meth:`JointCorrection.leads` order: outer yaw, outer pitch, wrist pitch, wrist yaw
BACKLASH_JOINTS = (0, 1, 4, 5)


def touch_rolls(n: int, spread_rad: float = TOUCH_ROLL_SPREAD_RAD) -> Array:
    """The API-correction protocol's roll for each of ``n`` touches (rad, from the operator's usual
    grip): spread over +-``spread_rad`` in van der Corput order, so that any first k touches (the
    fit set, then the held-out ones) turn the instrument over the whole range.

    Why: a control point off the tool file, a bent shaft and the wrist all displace the tip in
    directions that turn with the roll; touches at one roll cannot tell these from a joint offset,
    and a tool that works at another roll (the twin's wire chaser: about 200 deg from the touches'
    grip) then carries a wrong correction (measured: 2.69 -> 1.96 mm on one robot's run with
    noise-free touches)."""

    def radical_inverse(i: int) -> float:  # base 2: 1/2, 1/4, 3/4, 1/8, ...
        f, denom = 0.0, 1.0
        while i:
            denom *= 2.0
            f += (i % 2) / denom
            i //= 2
        return f

    # the two ends of the range first, then the middle, the quarters, the eighths...
    out = np.array([0.0, 1.0, *(radical_inverse(k - 1) for k in range(2, n))])[:n]
    return (2.0 * out - 1.0) * spread_rad


class BacklashTracker:
    """The play operator run on a PSM's reported outer yaw and pitch and wrist pitch and yaw, sample
    by sample in time order.

    The reported joints lead the links by the backlash in the direction of the last motion; fed
    the reported joints, it returns that lead (the follower of the reported signal is the link).
    """

    def __init__(self, backlash: ArrayLike) -> None:
        b = np.abs(np.asarray(backlash, dtype=np.float64).ravel())
        self.backlash = np.r_[b, np.zeros(4 - b.size)] if b.size < 4 else b[:4]
        self.follower: Array | None = None

    def update(self, q_reported: ArrayLike) -> Array:
        q = np.asarray(q_reported, dtype=np.float64)[list(BACKLASH_JOINTS)]
        self.follower = (
            q.copy() if self.follower is None else np.clip(self.follower, q - self.backlash, q + self.backlash)
        )
        return q - self.follower


#: how far beyond the touched region's box a pose-dependent correction holds whole (m): a tool a
#: centimetre above or beside the touched pads is where they were
SUPPORT_MARGIN_M = 0.01
#: over how much further it fades to the rigid correction (m)
SUPPORT_FADE_M = 0.03


@dataclass(frozen=True)
class Support:
    """Where a correction was fitted: a box along the principal axes of the touched tool positions
    (RCM frame, metres), with the margin it holds over and the distance it fades over beyond it."""

    centre: Array
    axes: Array  # (3, 3), rows: the principal directions
    half: Array  # (3,) half-extents along them
    margin_m: float = SUPPORT_MARGIN_M
    fade_m: float = SUPPORT_FADE_M

    @staticmethod
    def of_points(p_rcm: ArrayLike) -> Support:
        p = np.asarray(p_rcm, dtype=np.float64).reshape(-1, 3)
        centre = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - centre)
        local = (p - centre) @ vt.T
        return Support(centre, vt, np.abs(local).max(axis=0))

    def distances(self, p_rcm: ArrayLike) -> Array:
        """How far each of the points (N, 3) is outside the box (0 inside), metres."""
        local = (np.asarray(p_rcm, dtype=np.float64).reshape(-1, 3) - self.centre) @ self.axes.T
        return np.linalg.norm(np.maximum(np.abs(local) - self.half, 0.0), axis=1)

    def weights(self, p_rcm: ArrayLike) -> Array:
        """Per point (N, 3): 1 within the margin, 0 beyond the fade, smooth (a cubic) between."""
        t = np.clip((self.distances(p_rcm) - self.margin_m) / max(self.fade_m, 1e-9), 0.0, 1.0)
        return 1.0 - t * t * (3.0 - 2.0 * t)

    def distance(self, p_rcm: ArrayLike) -> float:
        """How far ``p_rcm`` is outside the box (0 inside), metres."""
        return float(self.distances(p_rcm)[0])

    def weight(self, p_rcm: ArrayLike) -> float:
        """1 within the margin, 0 beyond the fade, smooth (a cubic) between."""
        return float(self.weights(p_rcm)[0])

    def to_dict(self) -> dict[str, Any]:
        return {
            "centre": [float(v) for v in self.centre],
            "axes": [[float(v) for v in row] for row in self.axes],
            "half": [float(v) for v in self.half],
            "margin_m": float(self.margin_m),
            "fade_m": float(self.fade_m),
        }

    @staticmethod
    def from_dict(data: dict[str, Any]) -> Support:
        out = Support(
            np.asarray(data["centre"], dtype=np.float64).reshape(3),
            np.asarray(data["axes"], dtype=np.float64).reshape(3, 3),
            np.asarray(data["half"], dtype=np.float64).reshape(3),
            float(data.get("margin_m", SUPPORT_MARGIN_M)),
            float(data.get("fade_m", SUPPORT_FADE_M)),
        )
        if not (np.isfinite(out.centre).all() and np.isfinite(out.axes).all() and np.isfinite(out.half).all()):
            raise ValueError("the correction's support holds NaN or infinite values")
        return out


@dataclass(frozen=True)
class JointCorrection:
    """Offsets (rad, rad, m) and scales of yaw, pitch and insertion, the sag ``k`` (1/m), the
    control point's offset ``tip_offset`` (m, tool frame), the backlash of the outer and wrist
    joints and the pivot's wobble (see the module docstring)."""

    kinematics: PSMKinematics
    offset: Array
    scale: Array
    sag_per_m: float
    tip_offset: Array = field(default_factory=lambda: np.zeros(3))
    #: half the dead band of the outer yaw and pitch (rad)
    backlash: Array = field(default_factory=lambda: np.zeros(2))
    #: half the dead band of the wrist pitch and yaw (rad)
    wrist_backlash: Array = field(default_factory=lambda: np.zeros(2))
    #: (3, 2) the tool's displacement in the RCM frame per radian of outer yaw and pitch (m/rad)
    wobble: Array = field(default_factory=lambda: np.zeros((3, 2)))
    #: where it was fitted, and the rigid correction there in this correction's RCM frame (what
    #: ``rcm_T_tool`` fades to away from the touches); None: held everywhere (an older rig)
    support: Support | None = None
    rigid_rcm: Array | None = None

    #: parameters in :meth:`vector` order
    SIZE = 20
    #: the parameters of a correction written before the wrist backlash and the wobble (read as zero)
    SIZE_V1 = 12

    @staticmethod
    def identity(kinematics: PSMKinematics) -> JointCorrection:
        return JointCorrection(kinematics, np.zeros(3), np.zeros(3), 0.0)

    @staticmethod
    def from_vector(kinematics: PSMKinematics, x: ArrayLike) -> JointCorrection:
        v = np.asarray(x, dtype=np.float64)
        if v.size == JointCorrection.SIZE_V1:
            v = np.r_[v, np.zeros(JointCorrection.SIZE - JointCorrection.SIZE_V1)]
        return JointCorrection(
            kinematics,
            v[:3].copy(),
            v[3:6].copy(),
            float(v[6]),
            v[7:10].copy(),
            v[10:12].copy(),
            v[12:14].copy(),
            v[14:20].reshape(3, 2).copy(),
        )

    def vector(self) -> Array:
        return np.r_[
            self.offset,
            self.scale,
            self.sag_per_m,
            self.tip_offset,
            self.backlash,
            self.wrist_backlash,
            self.wobble.ravel(),
        ]

    @property
    def half_widths(self) -> Array:
        """The four dead bands' half-widths in :data:`BACKLASH_JOINTS` order (rad)."""
        return np.abs(np.r_[self.backlash, self.wrist_backlash])

    def tracker(self) -> BacklashTracker:
        return BacklashTracker(self.half_widths)

    def leads(self, q_reported_stream: ArrayLike) -> Array:
        """(N, 4) backlash leads (outer yaw, pitch, wrist pitch, yaw) along a reported joint stream
        (N, 6) in time order."""
        q = np.asarray(q_reported_stream, dtype=np.float64)
        return play_operator(q[:, list(BACKLASH_JOINTS)], self.half_widths)

    def true_joints(self, q_reported: ArrayLike, lead: ArrayLike | None = None) -> Array:
        """The corrected joints of one sample (6,) or of many (N, 6) (``lead``: (4,) / (N, 4), or the
        outer joints' two)."""
        q = np.array(q_reported, dtype=np.float64)
        single = q.ndim == 1
        q = q.reshape(-1, 6)
        if lead is not None:
            d = np.asarray(lead, dtype=np.float64).reshape(q.shape[0], -1)
            q[:, :2] -= d[:, :2]
            if d.shape[1] >= 4:
                q[:, 4:6] -= d[:, 2:4]
        q[:, :3] = CENTRE + (q[:, :3] - self.offset - CENTRE) / (1.0 + self.scale)
        return q[0] if single else q

    def ecm_T_psm(
        self, ecm_T_psm: ArrayLike, q_reported: ArrayLike, cart_T_ecm: ArrayLike, lead: ArrayLike | None = None
    ) -> Array:
        """The corrected tool pose in the ECM frame from the console's ``measured_cp`` and ``measured_js``.

        The console's pose is ``ecm_T_rcm @ fk(q)``; the RCM pose is kept and the arm's part redone
        with the corrected joints and the sag (gravity from the reported ``cart_T_ecm``).
        ``lead``: the backlash leads of this sample (:class:`BacklashTracker` with
        :attr:`half_widths`: four values, or two for the outer joints only; None: no backlash term).
        """
        one = None if lead is None else np.asarray(lead, dtype=np.float64)[None]
        T = np.asarray(ecm_T_psm, dtype=np.float64)[None]
        return self.ecm_T_psm_many(T, np.asarray(q_reported, dtype=np.float64)[None], cart_T_ecm, one)[0]

    def reported_rcm(self, ecm_T_psm: ArrayLike, q_reported: ArrayLike, cart_T_ecm: ArrayLike) -> tuple[Array, Array]:
        """What the correction keeps of a sample (or of stacks: (N, 4, 4), (N, 6), one or (N, 4, 4)
        ``cart_T_ecm``): the RCM's pose in the ECM frame and gravity in the RCM frame (from the
        reported ``cart_T_ecm``)."""
        T = np.asarray(ecm_T_psm, dtype=np.float64)
        ecm_T_rcm = T @ invert(self.kinematics.fk(np.asarray(q_reported, dtype=np.float64)))
        C = np.asarray(cart_T_ecm, dtype=np.float64)
        g_ecm = np.swapaxes(C[..., :3, :3], -1, -2) @ GRAVITY_CART
        g_rcm = (np.swapaxes(ecm_T_rcm[..., :3, :3], -1, -2) @ g_ecm[..., None])[..., 0]
        return ecm_T_rcm, g_rcm

    def rcm_T_tool(self, q_reported: ArrayLike, g_rcm: ArrayLike, lead: ArrayLike | None = None) -> Array:
        """The corrected tool pose in the RCM frame (the arm's part of :meth:`ecm_T_psm`); away from
        the touches (:attr:`support`) faded to the rigid correction."""
        one = None if lead is None else np.asarray(lead, dtype=np.float64)[None]
        Q = np.asarray(q_reported, dtype=np.float64)[None]
        return self.rcm_T_tool_many(Q, np.asarray(g_rcm, dtype=np.float64)[None], one)[0]

    def rcm_T_tool_many(self, q_reported: ArrayLike, g_rcm: ArrayLike, lead: ArrayLike | None = None) -> Array:
        """:meth:`rcm_T_tool` over stacks: joints (N, 6), gravity (N, 3), leads (N, 4) or (N, 2)."""
        Q = np.asarray(q_reported, dtype=np.float64).reshape(-1, 6)
        q_true = self.true_joints(Q, lead)
        out, _ = sagged_pose_many(self.kinematics, q_true, np.asarray(g_rcm, dtype=np.float64), self.sag_per_m)
        if self.tip_offset.any() or self.wobble.any():
            out[:, :3, 3] += out[:, :3, :3] @ self.tip_offset + q_true[:, :2] @ self.wobble.T
        if self.support is None or self.rigid_rcm is None:
            return out
        nominal = self.kinematics.fk(Q)
        w = self.support.weights(nominal[:, :3, 3])
        fade = w < 1.0
        if not fade.any():
            return out
        rigid = self.rigid_rcm @ nominal[fade]
        wf = w[fade]
        turn = Rotation.from_matrix(np.swapaxes(rigid[:, :3, :3], -1, -2) @ out[fade, :3, :3]).as_rotvec()
        blended = np.broadcast_to(np.eye(4), (int(fade.sum()), 4, 4)).copy()
        blended[:, :3, :3] = rigid[:, :3, :3] @ Rotation.from_rotvec(wf[:, None] * turn).as_matrix()
        blended[:, :3, 3] = wf[:, None] * out[fade, :3, 3] + (1.0 - wf[:, None]) * rigid[:, :3, 3]
        out[fade] = blended
        return out

    def guarded(self, touched_rcm: ArrayLike, rigid_rcm: ArrayLike) -> JointCorrection:
        """This correction held where it was fitted: over the box of the touched tool positions
        ``touched_rcm`` (RCM frame, from the reported joints), fading beyond it to ``rigid_rcm``
        (the rigid correction expressed in this correction's RCM frame)."""
        return replace(
            self, support=Support.of_points(touched_rcm), rigid_rcm=np.asarray(rigid_rcm, dtype=np.float64).copy()
        )

    def ecm_T_psm_many(
        self, ecm_T_psm: ArrayLike, q_reported: ArrayLike, cart_T_ecm: ArrayLike, lead: ArrayLike | None = None
    ) -> Array:
        """:meth:`ecm_T_psm` over stacks (N, 4, 4), (N, 6), (N, 4, 4) or one ``cart_T_ecm``, (N, 4)
        leads ((N, 2): the outer joints' only)."""
        T = np.asarray(ecm_T_psm, dtype=np.float64).reshape(-1, 4, 4)
        Q = np.asarray(q_reported, dtype=np.float64).reshape(len(T), -1)
        C = np.asarray(cart_T_ecm, dtype=np.float64)
        C = np.broadcast_to(C, (len(T), 4, 4)) if C.ndim == 2 else C
        D = None if lead is None else np.asarray(lead, dtype=np.float64).reshape(len(T), -1)
        ecm_T_rcm, g_rcm = self.reported_rcm(T, Q, C)
        return ecm_T_rcm @ self.rcm_T_tool_many(Q, g_rcm, D)

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": "joint offsets and scales (yaw, pitch, insertion), shaft sag, control point offset, "
            "backlash (outer and wrist), pivot wobble",
            "offset": [float(v) for v in self.offset],
            "scale": [float(v) for v in self.scale],
            "sag_per_m": float(self.sag_per_m),
            "tip_offset": [float(v) for v in self.tip_offset],
            "backlash": [float(v) for v in self.backlash],
            "wrist_backlash": [float(v) for v in self.wrist_backlash],
            "wobble": [[float(v) for v in row] for row in self.wobble],
            "centre": [float(v) for v in CENTRE],
            **({"support": self.support.to_dict()} if self.support is not None else {}),
            **({"rigid_rcm": self.rigid_rcm.tolist()} if self.rigid_rcm is not None else {}),
        }

    @staticmethod
    def from_dict(kinematics: PSMKinematics, data: dict[str, Any]) -> JointCorrection:
        try:
            out = JointCorrection(
                kinematics,
                np.asarray(data["offset"], dtype=np.float64).reshape(3),
                np.asarray(data["scale"], dtype=np.float64).reshape(3),
                float(data["sag_per_m"]),
                np.asarray(data.get("tip_offset", [0.0, 0.0, 0.0]), dtype=np.float64).reshape(3),
                np.asarray(data.get("backlash", [0.0, 0.0]), dtype=np.float64).reshape(2),
                np.asarray(data.get("wrist_backlash", [0.0, 0.0]), dtype=np.float64).reshape(2),
                np.asarray(data.get("wobble", np.zeros((3, 2))), dtype=np.float64).reshape(3, 2),
                Support.from_dict(data["support"]) if data.get("support") is not None else None,
                np.asarray(data["rigid_rcm"], dtype=np.float64).reshape(4, 4) if data.get("rigid_rcm") else None,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed joint correction ({exc})") from exc
        if (
            not np.isfinite(out.vector()).all()
            or np.any(np.abs(out.scale) > 0.5)
            or np.abs(out.tip_offset).max() > 0.02
            or np.abs(out.backlash).max() > 0.05
            or np.abs(out.wrist_backlash).max() > 0.1
            or np.abs(out.wobble).max() > 0.05
            or (out.rigid_rcm is not None and not np.isfinite(out.rigid_rcm).all())
        ):
            raise ValueError(f"joint correction out of range: {out.to_dict()}")
        return out
