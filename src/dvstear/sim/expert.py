"""Scripted performers: smooth, plausible demonstrations of the tasks, in the task frame.

The expert moves the ring along the wire (single-handed, PSM1; about 47 s like the paper's
expert) or carries beads from the basket to the 10 posts with both hands (PSM1 the right-hand
posts, PSM3 the left-hand ones). Jaws open and close, the clutch is pressed now and then (the
arm holds still meanwhile). The novice is the same plan, slower, with tremor, hesitations,
extra clutch presses and, in pick-and-place, dropped beads.

The result is a :class:`ScriptedRun`: task-frame tool poses and jaw angles per arm sampled at
100 Hz, the button timeline, segment marks and what the objects (ring, beads) do. Joint
trajectories for a given setup are made from it by inverse kinematics in :mod:`dvstear.sim.twin`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from dvstear.errors import DvstearError
from dvstear.geometry.transforms import invert
from dvstear.sim.motion import Key, min_jerk, sample_keys, smooth_noise
from dvstear.tasks.definition import TaskDefinition

Array = NDArray[np.float64]

__all__ = ["EXPERT", "NOVICE", "ObjectPhase", "Performer", "ScriptedRun", "follower", "script_run"]

SCRIPT_RATE_HZ = 100.0
#: How deep the jaws grip an object (metres from the jaw pivot).
GRIP_DEPTH_M = 0.006


@dataclass(frozen=True)
class Performer:
    """How someone performs: speed factor, tremor amplitude (m), hesitations, failure rate.

    ``variant`` tells apart performances of the same seed (a study's participants and trials, on
    one robot whose seed stays the same); 0 is the built-in performers' stream."""

    name: str
    speed: float
    tremor_m: float
    hesitations: int
    extra_clutches: int
    drop_probability: float
    variant: int = 0
    #: a follower (:func:`follower`): the expert's run this much later (s) ...
    follow_lag_s: float = 0.0
    #: ... and this far off (task frame, m): what live follow scoring should find
    follow_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


EXPERT = Performer("expert", speed=1.0, tremor_m=0.0003, hesitations=0, extra_clutches=0, drop_probability=0.0)
NOVICE = Performer("novice", speed=0.6, tremor_m=0.0016, hesitations=4, extra_clutches=3, drop_probability=0.2)


def follower(lag_s: float, offset_m: tuple[float, float, float], tremor_m: float = 0.0008) -> Performer:
    """A novice who follows the ghosts: the expert's run of the same seed ``lag_s`` behind the
    playback's start and ``offset_m`` off in the task frame, with tremor (the ground truth of live
    follow scoring)."""
    return Performer(
        "follower",
        speed=1.0,
        tremor_m=tremor_m,
        hesitations=0,
        extra_clutches=0,
        drop_probability=0.0,
        follow_lag_s=float(lag_s),
        follow_offset_m=(float(offset_m[0]), float(offset_m[1]), float(offset_m[2])),
    )


@dataclass(frozen=True)
class ObjectPhase:
    """From ``t_s`` on, an object is either ``fixed`` at ``s_T_obj`` or ``held`` by ``arm`` at ``psm_T_obj``."""

    t_s: float
    mode: str
    pose: Array
    arm: str | None = None


@dataclass(frozen=True)
class ScriptedRun:
    task: TaskDefinition
    performer: Performer
    t_s: Array
    s_T_psm: dict[str, Array]
    jaw: dict[str, Array]
    clutch: list[tuple[float, float]]
    segments: dict[str, float]
    objects: dict[str, list[ObjectPhase]]
    outcome: dict[str, object] = field(default_factory=dict)
    #: moments (s) the operator taps the camera pedal to accept something (fiducial touches)
    camera_taps: list[float] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def arms(self) -> tuple[str, ...]:
        return tuple(self.s_T_psm)


def _frame(z_axis: Array, y_hint: Array, origin: Array) -> Array:
    z = z_axis / np.linalg.norm(z_axis)
    y = y_hint - (y_hint @ z) * z
    y /= np.linalg.norm(y)
    out = np.eye(4)
    # y x z written out (np.cross costs more than the rest of this per call, and scripts call it per sample)
    out[:3, 0] = (y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2], y[0] * z[1] - y[1] * z[0])
    out[:3, 1] = y
    out[:3, 2] = z
    out[:3, 3] = origin
    return out


def _dots(a: Array, b: Array) -> Array:
    """Row-wise dot products of two (N, 3) stacks."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _norms(a: Array) -> Array:
    """Row-wise lengths of an (N, 3) stack, as a column (N, 1)."""
    return np.sqrt(_dots(a, a))[:, None]


def _frames(z_axis: Array, y_hint: Array) -> Array:
    """:func:`_frame` for stacks (N, 3) of axes and hints; origins at zero."""
    z = z_axis / _norms(z_axis)
    y = y_hint - _dots(y_hint, z)[:, None] * z
    y /= _norms(y)
    out = np.zeros((z.shape[0], 4, 4))
    out[:, 3, 3] = 1.0
    out[:, :3, 0] = np.stack(
        [
            y[:, 1] * z[:, 2] - y[:, 2] * z[:, 1],
            y[:, 2] * z[:, 0] - y[:, 0] * z[:, 2],
            y[:, 0] * z[:, 1] - y[:, 1] * z[:, 0],
        ],
        axis=1,
    )
    out[:, :3, 1] = y
    out[:, :3, 2] = z
    return out


#: Nominal tool axis (task frame) of each arm: down, towards the middle, away from the surgeon.
APPROACH = {"PSM1": np.array([-0.45, 0.15, -0.88]), "PSM3": np.array([0.45, 0.15, -0.88])}
#: Where each arm's port (RCM) usually is, task frame: the scripts aim the tools from there.
PORT = {"PSM1": np.array([0.09, -0.03, 0.15]), "PSM3": np.array([-0.09, -0.03, 0.15])}
#: Angle between the ring's axis and the tool axis (the ring's handle is bent).
RING_TILT_RAD = np.deg2rad(60.0)
REST = {"PSM1": np.array([0.040, -0.022, 0.045]), "PSM3": np.array([-0.040, -0.022, 0.045])}


def _rest_pose(arm: str) -> Array:
    return _frame(APPROACH[arm], np.array([1.0, 0.0, 0.0]) if arm == "PSM1" else np.array([-1.0, 0.0, 0.0]), REST[arm])


def _still_envelope(t: Array, clutch: list[tuple[float, float]], ramp_s: float = 0.3) -> Array:
    """1 while the hands move freely, 0 while the clutch is pressed (smooth ramps): tremor only
    reaches the tool while the master is engaged."""
    env = np.ones(t.size)
    for on, off in clutch:
        before = np.clip((on - t) / ramp_s, 0.0, 1.0)
        after = np.clip((t - off) / ramp_s, 0.0, 1.0)
        env = np.minimum(env, np.maximum(min_jerk(before), min_jerk(after)))
    return env


def _timeline(durations: list[tuple[str, float]]) -> list[tuple[str, float, float]]:
    out, t = [], 0.0
    for name, d in durations:
        out.append((name, t, t + d))
        t += d
    return out


def _still(
    arm: str, t: Array, rng: np.random.Generator, performer: Performer, clutch: list[tuple[float, float]]
) -> tuple[Array, Array]:
    pose = np.repeat(_rest_pose(arm)[None], t.size, axis=0)
    pose[:, :3, 3] += smooth_noise(rng, t, 0.3 * performer.tremor_m, 0.5) * _still_envelope(t, clutch)[:, None]
    return pose, np.zeros(t.size)


def _ring_poses(center: Array, tang: Array, port: Array, beta: float, ring_in_psm: Array) -> Array:
    """The tool poses (N, 4, 4) holding the ring's centre at ``center`` (N, 3): the tool axis on the
    cone of half-angle ``beta`` about the wire's tangent ``tang``, as close as it gets to the shaft
    from ``port``; ``ring_in_psm`` is the ring's centre in the tool frame. Every sample at once (a
    Python loop over the samples was most of a run's cost; the same to the bit)."""
    d = center - port
    d /= _norms(d)
    along = _dots(d, tang)
    s = np.where(along >= 0, 1.0, -1.0)[:, None]
    u = d - along[:, None] * tang
    u /= _norms(u)
    z = s * np.cos(beta) * tang + np.sin(beta) * u
    y = s * tang - np.cos(beta) * z
    poses = _frames(z, y)
    poses[:, :3, 3] = center - poses[:, :3, :3] @ ring_in_psm
    return poses


def _wire_chaser(task: TaskDefinition, performer: Performer, rng: np.random.Generator) -> ScriptedRun:
    wc = task.wire_chaser
    assert wc is not None
    speed = performer.speed
    # Path fractions where the performer stops: clutch presses (and a novice's hesitations).
    s0, sh, s1 = wc.marks["start"], wc.marks["half_way"], wc.marks["end"]
    stops_1 = sorted([0.5 * (s0 + sh)] + list(rng.uniform(s0 + 0.05, sh - 0.05, performer.hesitations // 2)))
    stops_2 = sorted(
        [0.5 * (sh + s1)] + list(rng.uniform(sh + 0.05, s1 - 0.05, performer.hesitations - performer.hesitations // 2))
    )
    pieces: list[tuple[str, float, float, float]] = [("hold", 3.2, s0, s0)]  # (kind, duration, u_from, u_to)
    for stops, a, b, mark in ((stops_1, s0, sh, "half_way"), (stops_2, sh, s1, "end")):
        points = [a, *stops, b]
        for k in range(len(points) - 1):
            span = points[k + 1] - points[k]
            pieces.append(("move", 18.0 * span / (sh - s0) / speed, points[k], points[k + 1]))
            if k < len(points) - 2:
                is_clutch = k == 0 or k <= performer.extra_clutches
                pieces.append(
                    (
                        "clutch" if is_clutch else "hesitate",
                        1.0 if is_clutch else float(rng.uniform(0.8, 2.0)),
                        points[k + 1],
                        points[k + 1],
                    )
                )
        pieces.append(("mark:" + mark, 2.0 if mark == "half_way" else 1.0, b, b))
    t_move_end = sum(p[1] for p in pieces)
    release = [("open", 0.6), ("retract", 1.6), ("close", 0.6)]
    duration = t_move_end + sum(d for _, d in release)
    t = np.arange(0.0, duration + 1e-9, 1.0 / SCRIPT_RATE_HZ)
    u = np.empty(t.size)
    clutch, segments = [], {"start": 0.0}
    t_acc = 0.0
    for kind, d, ua, ub in pieces:
        sel = (t >= t_acc) & (t <= t_acc + d)
        u[sel] = ua + (ub - ua) * min_jerk((t[sel] - t_acc) / d)
        if kind == "clutch":
            clutch.append((t_acc + 0.1, t_acc + d - 0.1))
        if kind.startswith("mark:"):
            segments[kind[5:]] = t_acc
        t_acc += d
    u[t > t_move_end] = s1
    # Ring centre on the wire plus the performer's tremor perpendicular to the wire.
    arc = wc.arc_length_m
    pts = wc.wire_points_s
    tangents = np.gradient(pts, arc, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    target = u * arc[-1]
    center = np.stack([np.interp(target, arc, pts[:, k]) for k in range(3)], axis=1)
    tang = np.stack([np.interp(target, arc, tangents[:, k]) for k in range(3)], axis=1)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    wobble = smooth_noise(rng, t, performer.tremor_m, 0.4) * _still_envelope(t, clutch)[:, None]
    wobble -= np.sum(wobble * tang, axis=1, keepdims=True) * tang
    center += wobble
    # The ring's handle holds it at RING_TILT to the tool axis. The tool axis is chosen on the cone
    # of that angle around the wire's tangent, as close as possible to the shaft coming from PSM1's
    # usual port (a task-frame position, so the script is the same in every setup).
    beta = RING_TILT_RAD
    psm_T_ring = np.eye(4)
    n_tool = np.array([0.0, np.sin(beta), np.cos(beta)])
    e_tool = np.array([0.0, -np.cos(beta), np.sin(beta)])
    psm_T_ring[:3, :3] = np.column_stack([e_tool, np.cross(n_tool, e_tool), n_tool])
    psm_T_ring[:3, 3] = [0.0, 0.0, GRIP_DEPTH_M + wc.ring_stem_length_m] + wc.ring_major_radius_m * e_tool
    poses = _ring_poses(center, tang, PORT["PSM1"], beta, psm_T_ring[:3, 3])
    jaw = np.zeros(t.size)
    t_open = t_move_end
    sel = t > t_open
    jaw[sel] = 0.7 * min_jerk((t[sel] - t_open) / 0.6)
    back = (t > t_open + 0.6) & (t <= t_open + 2.2)
    gone = t > t_open + 2.2
    retract = np.zeros(t.size)
    retract[back] = 0.015 * min_jerk((t[back] - t_open - 0.6) / 1.6)
    retract[gone] = 0.015
    poses[:, :3, 3] -= retract[:, None] * poses[:, :3, 2]
    jaw[gone] = 0.7 * (1.0 - min_jerk((t[gone] - t_open - 2.2) / 0.6))
    segments["release"] = t_open
    i_open = int(np.searchsorted(t, t_open))
    objects = {
        "ring": [
            ObjectPhase(0.0, "held", psm_T_ring, "PSM1"),
            ObjectPhase(float(t[i_open]), "fixed", poses[i_open] @ psm_T_ring),
        ]
    }
    idle_pose, idle_jaw = _still("PSM3", t, rng, performer, clutch)
    # the surgeon taps the camera pedal at the start, half-way and end marks (segment marks)
    taps = [0.2, segments["half_way"], segments["end"]]
    return ScriptedRun(
        task=task,
        performer=performer,
        t_s=t,
        camera_taps=taps,
        s_T_psm={"PSM1": poses, "PSM3": idle_pose},
        jaw={"PSM1": jaw, "PSM3": idle_jaw},
        clutch=clutch,
        segments=segments,
        objects=objects,
        outcome={"hand": "PSM1"},
    )


def _pick_and_place(task: TaskDefinition, performer: Performer, rng: np.random.Generator) -> ScriptedRun:
    pp = task.pick_and_place
    assert pp is not None
    speed = performer.speed
    floor = 0.001
    n = min(pp.bead_count, len(pp.posts))
    # Beads lie flat in the basket in two rows.
    per_row = (n + 1) // 2
    span = pp.basket_size_m[0] - 2.0 * (pp.bead_major_radius_m + pp.bead_minor_radius_m) - 0.002
    row_y = 0.5 * pp.basket_size_m[1] - (pp.bead_major_radius_m + pp.bead_minor_radius_m) - 0.0005
    xs = np.array([np.linspace(-0.5, 0.5, per_row)[i % per_row] * span for i in range(n)])
    ys = np.array([row_y if i < per_row else -row_y for i in range(n)])
    bead_start = [
        pp.basket_center_s + np.array([x, y, floor + pp.bead_minor_radius_m]) for x, y in zip(xs, ys, strict=True)
    ]
    # Right-hand posts (x > 0) for PSM1, left-hand ones for PSM3; front row first, outside in.
    order = sorted(range(len(pp.posts)), key=lambda i: (pp.posts[i].row != "front", -abs(pp.posts[i].base_s[0])))
    keys: dict[str, list[Key]] = {arm: [Key(0.0, _rest_pose(arm), 0.0)] for arm in ("PSM1", "PSM3")}
    objects: dict[str, list[ObjectPhase]] = {}
    clutch: list[tuple[float, float]] = []
    segments: dict[str, float] = {"start": 0.0}
    success: dict[str, bool] = {}
    t = 1.0
    beads_for_side = {"PSM1": [i for i in range(n) if xs[i] > 0][::-1], "PSM3": [i for i in range(n) if xs[i] <= 0]}
    hesitate_at = set(rng.choice(len(order), size=min(performer.hesitations, len(order)), replace=False).tolist())
    for step, post_index in enumerate(order):
        post = pp.posts[post_index]
        arm = "PSM1" if post.base_s[0] > 0 else "PSM3"
        if not beads_for_side[arm]:
            arm = "PSM3" if arm == "PSM1" else "PSM1"
        bead = beads_for_side[arm].pop(0)
        rest = _rest_pose(arm)
        # Bead hangs from the jaws: its centre one major radius beyond the grip, its axis vertical.
        horiz = rest[:3, 2] * np.array([1.0, 1.0, 0.0])
        horiz /= np.linalg.norm(horiz)

        def tool_for(bead_center: Array, rest: Array = rest, horiz: Array = horiz) -> Array:
            pose = rest.copy()
            grasp = bead_center - pp.bead_major_radius_m * horiz
            pose[:3, 3] = grasp - GRIP_DEPTH_M * rest[:3, 2]
            return pose

        s_T_grasp = tool_for(bead_start[bead])
        psm_T_bead = invert(s_T_grasp) @ _translation(bead_start[bead])
        lift = np.array([0.0, 0.0, 0.012])
        above_post = post.top_s + np.array([0.0, 0.0, 0.006])
        on_post = post.top_s - np.array([0.0, 0.0, 0.003])
        drop = rng.random() < performer.drop_probability
        if drop:
            on_post = on_post + np.array([rng.uniform(0.003, 0.005) * rng.choice([-1, 1]), -0.004, 0.0])
        d = 1.0 / speed
        k = keys[arm]
        t0 = t
        if step in hesitate_at:
            t += float(rng.uniform(1.0, 2.5))
        seq = [
            (0.9 * d, tool_for(bead_start[bead] + lift), 0.8),
            (0.6 * d, s_T_grasp, 0.8),
            (0.4 * d, s_T_grasp, -0.1),
            (0.6 * d, tool_for(bead_start[bead] + lift), -0.1),
            (1.2 * d, tool_for(above_post), -0.1),
            (0.7 * d, tool_for(on_post), -0.1),
            (0.4 * d, tool_for(on_post), 0.8),
            (0.5 * d, tool_for(above_post + np.array([0.0, 0.0, 0.006])), 0.8),
            (0.8 * d, rest, 0.0),
        ]
        k.append(Key(t, k[-1].s_T_psm, k[-1].jaw))
        for dt, pose, jaw in seq:
            t += dt
            k.append(Key(t, pose, jaw))
        t_grasp = t0 + (t - t0) - sum(s[0] for s in seq[2:])
        t_release = t - sum(s[0] for s in seq[6:])
        rest_on = (
            post.base_s + np.array([0.0, 0.0, pp.bead_minor_radius_m])
            if not drop
            else (np.array([on_post[0], on_post[1], pp.bead_minor_radius_m]))
        )
        objects[f"bead{bead + 1}"] = [
            ObjectPhase(0.0, "fixed", _translation(bead_start[bead])),
            ObjectPhase(t_grasp, "held", psm_T_bead, arm),
            ObjectPhase(t_release, "fixed", _translation(rest_on)),
        ]
        success[post.name] = not drop
        segments[f"post_{post.name}"] = t0
        if step == len(order) // 2:
            segments["half_way"] = t0
        if step % 3 == 2 or step < performer.extra_clutches:
            clutch.append((t + 0.1, t + 0.9))
            t += 1.0
    for i in range(n, pp.bead_count):
        objects[f"bead{i + 1}"] = [
            ObjectPhase(0.0, "fixed", _translation(bead_start[i] if i < len(bead_start) else pp.basket_center_s))
        ]
    t += 1.0
    segments["end"] = t
    times = np.arange(0.0, t + 1e-9, 1.0 / SCRIPT_RATE_HZ)
    poses, jaws = {}, {}
    for arm, k in keys.items():
        k.append(Key(t, k[-1].s_T_psm, k[-1].jaw))
        clean = [k[0]]
        for key in k[1:]:
            if key.t_s > clean[-1].t_s + 1e-9:
                clean.append(key)
        p, j = sample_keys(clean, times)
        p[:, :3, 3] += smooth_noise(rng, times, performer.tremor_m, 0.6) * _still_envelope(times, clutch)[:, None]
        poses[arm], jaws[arm] = p, j
    return ScriptedRun(
        task=task,
        performer=performer,
        t_s=times,
        s_T_psm=poses,
        jaw=jaws,
        clutch=clutch,
        segments=segments,
        objects=objects,
        outcome={"success": success},
        # the camera pedal at the start, half-way (the first bead of the second half) and end marks
        camera_taps=[0.2, segments.get("half_way", 0.5 * t), segments["end"]],
    )


def _translation(p: Array) -> Array:
    out = np.eye(4)
    out[:3, 3] = p
    return out


def touch_script(
    task: TaskDefinition,
    arm: str,
    fiducials: list[str],
    seed: int = 0,
    jaw_length_m: float = 0.0102,
    touch_error_m: float = 0.0,
    touch_press_m: float = 0.0,
    tilt_rad: float = 0.0,
    roll_rad: float = 0.0,
    protocol_rolls: ArrayLike | None = None,
) -> ScriptedRun:
    """The operator touches ``fiducials`` (task fiducial names) in turn with ``arm``'s closed jaw tips,
    tapping the camera pedal while each touch is held (the API-correction collection, paper s. II-D).
    The other arm waits at rest.

    An operator's touch is never exact: the tip lands off the fiducial by a normal error of
    ``touch_error_m`` per axis across the tool (kept within 3 of them) and presses into the pad by
    0.1 mm to ``touch_press_m`` along the tool (``outcome["touch_offsets_s"]`` keeps each offset).
    Nor does the operator hold one orientation: each touch tilts the tool by up to ``tilt_rad`` and
    rolls it by up to ``roll_rad`` from the roll the protocol asks for that touch
    (``protocol_rolls``, rad from the rest orientation, one per fiducial: the API-correction
    protocol's :func:`~dvstear.kinematics.correction.touch_rolls`; None: the rest orientation).
    """
    unknown = [f for f in fiducials if f not in task.fiducials]
    if unknown:
        raise DvstearError(f"task {task.name} has no fiducials {', '.join(unknown)}")
    rng = np.random.default_rng([seed, 7])
    rest = _rest_pose(arm)
    keys = [Key(0.0, rest, 0.0)]
    taps, segments = [], {"start": 0.0}
    offsets: dict[str, list[float]] = {}
    touch_rng = np.random.default_rng([seed, 17])
    t = 1.0
    keys.append(Key(t, rest, 0.0))
    asked = np.zeros(len(fiducials)) if protocol_rolls is None else np.asarray(protocol_rolls, dtype=np.float64)
    if asked.shape != (len(fiducials),):
        raise DvstearError(f"{asked.size} protocol rolls for {len(fiducials)} fiducials")
    for name, asked_roll in zip(fiducials, asked, strict=True):
        touch = rest.copy()
        touch[:3, :3] = Rotation.from_rotvec(asked_roll * rest[:3, 2]).as_matrix() @ rest[:3, :3]
        if tilt_rad > 0.0 or roll_rad > 0.0:
            axis = touch_rng.normal(0.0, 1.0, 2)
            axis = axis / max(float(np.linalg.norm(axis)), 1e-12)
            tilt = touch_rng.uniform(0.0, tilt_rad) * (axis[0] * rest[:3, 0] + axis[1] * rest[:3, 1])
            roll = touch_rng.uniform(-roll_rad, roll_rad) * rest[:3, 2]
            touch[:3, :3] = (
                Rotation.from_rotvec(tilt).as_matrix() @ Rotation.from_rotvec(roll).as_matrix() @ touch[:3, :3]
            )
        miss = np.zeros(3)
        if touch_error_m > 0.0 or touch_press_m > 0.0:
            across = touch_rng.normal(0.0, touch_error_m, 2)
            norm = float(np.linalg.norm(across))
            if norm > 3.0 * touch_error_m:  # a touch further off is seen, and made again
                across *= 3.0 * touch_error_m / norm
            press = touch_rng.uniform(min(0.0001, touch_press_m), touch_press_m) if touch_press_m > 0 else 0.0
            miss = across[0] * touch[:3, 0] + across[1] * touch[:3, 1] + press * touch[:3, 2]
        offsets[name] = miss.tolist()
        touch[:3, 3] = task.fiducials[name] + miss - jaw_length_m * touch[:3, 2]
        above = touch.copy()
        above[:3, 3] -= 0.008 * touch[:3, 2]
        t += 1.0
        keys.append(Key(t, above, 0.0))
        t += 0.7
        keys.append(Key(t, touch, 0.0))
        segments[f"touch_{name}"] = t
        taps.append(t + 0.5)
        t += 1.0
        keys.append(Key(t, touch, 0.0))
        t += 0.5
        keys.append(Key(t, above, 0.0))
    t += 1.0
    keys.append(Key(t, rest, 0.0))
    segments["end"] = t
    times = np.arange(0.0, t + 1e-9, 1.0 / SCRIPT_RATE_HZ)
    poses, jaw = sample_keys(keys, times)
    other = "PSM3" if arm == "PSM1" else "PSM1"
    idle, idle_jaw = _still(other, times, rng, EXPERT, [])
    return ScriptedRun(
        task=task,
        performer=EXPERT,
        t_s=times,
        s_T_psm={arm: poses, other: idle} if arm == "PSM1" else {other: idle, arm: poses},
        jaw={arm: jaw, other: idle_jaw},
        clutch=[],
        segments=segments,
        objects={},
        outcome={"touched": list(fiducials), "touch_offsets_s": offsets},
        camera_taps=taps,
    )


def script_run(task: TaskDefinition, performer: Performer = EXPERT, seed: int = 0) -> ScriptedRun:
    """The scripted demonstration of ``task`` by ``performer``; the same seed gives the same run."""
    if performer.name == "follower":
        return _follow(script_run(task, EXPERT, seed), performer, seed)
    key = [seed, 1 if performer.name == "novice" else 0]
    rng = np.random.default_rng(key + [performer.variant] if performer.variant else key)
    if task.wire_chaser is not None:
        return _wire_chaser(task, performer, rng)
    if task.pick_and_place is not None:
        return _pick_and_place(task, performer, rng)
    raise DvstearError(f"task {task.name}: the scripted performers know wire-chaser and pick-and-place tasks only")


def _follow(run: ScriptedRun, performer: Performer, seed: int) -> ScriptedRun:
    """``run`` delayed by the performer's lag (holding its first pose meanwhile), moved by its offset,
    with its tremor: a novice following the expert's ghosts."""
    lag = performer.follow_lag_s
    t = np.arange(0.0, run.duration_s + lag + 1e-9, 1.0 / SCRIPT_RATE_HZ)
    src = np.clip(t - lag, 0.0, run.duration_s)
    idx = np.clip(np.searchsorted(run.t_s, src), 0, run.t_s.size - 1)
    rng = np.random.default_rng([seed, 3])
    poses, jaws = {}, {}
    for arm, P in run.s_T_psm.items():
        out = P[idx].copy()
        out[:, :3, 3] += np.asarray(performer.follow_offset_m) + smooth_noise(rng, t, performer.tremor_m, 4.0)
        poses[arm] = out
        jaws[arm] = run.jaw[arm][idx]

    def later(phases: list[ObjectPhase]) -> list[ObjectPhase]:
        return [dataclasses.replace(ph, t_s=ph.t_s + lag if ph.t_s > 0 else ph.t_s) for ph in phases]

    return ScriptedRun(
        run.task,
        performer,
        t,
        poses,
        jaws,
        [(a + lag, b + lag) for a, b in run.clutch],
        {k: v + lag for k, v in run.segments.items()},
        {k: later(v) for k, v in run.objects.items()},
        {**run.outcome, "follow_lag_s": lag, "follow_offset_m": list(performer.follow_offset_m)},
        [c + lag for c in run.camera_taps],
    )
