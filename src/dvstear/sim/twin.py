"""The simulated dVRK: true and reported kinematics of a patient cart running a scripted performer.

``DVRKTwin`` owns the truth. What a real console would publish (reported kinematics with the
robot's mechanics of :mod:`dvstear.sim.physics` and the other errors of :mod:`dvstear.sim.errors`)
comes out through :meth:`DVRKTwin.reported_arm` and the sources in :mod:`dvstear.sim.sources`; the
ground truth is reachable only through :meth:`DVRKTwin.evaluation`, for accuracy measurements,
never by the pipeline.

Time: absolute stamps (integer ns) on the session's clock; the run starts at ``epoch_ns``.
Before the start the arms wait at their first pose; after the end they hold the last one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import PchipInterpolator

import dvstear.sim.physics as physics
from dvstear.errors import DvstearError
from dvstear.geometry.transforms import invert
from dvstear.kinematics.arms import PSMKinematics
from dvstear.kinematics.cart import PatientCart
from dvstear.kinematics.correction import touch_rolls
from dvstear.kinematics.ik import psm_ik_track
from dvstear.kinematics.tools import InstrumentGeometry, instrument_geometry
from dvstear.sim.cache import _offsets_cache_read, _offsets_cache_write, _plan_cache_read, _plan_cache_write
from dvstear.sim.collision import ring_wire_clearance, ring_wire_contacts
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.errors import ErrorModel, built_task, session_optics
from dvstear.sim.expert import EXPERT, Performer, ScriptedRun, script_run, touch_script
from dvstear.sim.motion import min_jerk
from dvstear.sim.setups import PSM_NAMES, Setup, load_setup
from dvstear.sources.base import ArmState, ButtonEvent
from dvstear.tasks.definition import TaskDefinition, load_task

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = ["DVRKTwin", "EcmMove", "TwinTruth"]

PSM_JOINTS = ("yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw")
ECM_JOINTS = ("yaw", "pitch", "insertion", "roll")
#: Inverse kinematics nodes per second when turning the script into joint trajectories.
PLAN_RATE_HZ = 20.0
GRAVITY_CART = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class EcmMove:
    """The operator moves the endoscope: ECM joints change by ``delta`` over ``duration_s`` from ``t_s``.

    The console's camera pedal is pressed meanwhile.
    """

    t_s: float
    duration_s: float
    delta: tuple[float, float, float, float]


@dataclass
class _Plan:
    spline: PchipInterpolator
    t_nodes: Array
    jaw_t: Array
    jaw: Array


# What a twin plans (the scripted run, the joint trajectories by IK, the setup-joint offsets) depends
# only on its task, setup, seed, performer, script and error model, and takes seconds: twins that
# share those (the same cart in a demo, a calibration and its tests) share the results, read-only.
_SHARED_MAX = 32
_shared: OrderedDict[str, dict[str, Any]] = OrderedDict()
_shared_lock = threading.Lock()


def _shared_entry(key: str) -> dict[str, Any]:
    with _shared_lock:
        entry = _shared.get(key)
        if entry is None:
            entry = _shared[key] = {}
            while len(_shared) > _SHARED_MAX:
                _shared.popitem(last=False)
        else:
            _shared.move_to_end(key)
        return entry


#: samples per block of the reported joints' noise (:meth:`DVRKTwin._sample_noise`)
NOISE_BLOCK = 256


def _offsets_at(t: Array, d: Array, t_s: ArrayLike) -> Array:
    """Linear interpolation of the physics' offsets ``d`` (M, n), tabulated at the evenly spaced
    times ``t`` (M,), at the times ``t_s`` (N,): (N, n), held at the ends."""
    k = np.clip((np.asarray(t_s, dtype=float).reshape(-1) - t[0]) * REPORT_RATE_HZ, 0.0, t.size - 1.0)
    i = np.minimum(k.astype(np.int64), t.size - 2)
    f = (k - i)[:, None]
    return np.asarray((1.0 - f) * d[i] + f * d[i + 1])


def _seed_ints(*parts: object) -> list[int]:
    digest = hashlib.sha256(repr(parts).encode()).digest()
    return [int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4)]


_robots: OrderedDict[tuple[int, str], physics.RobotPhysics] = OrderedDict()


def robot_physics(robot_seed: int, magnitudes: physics.Magnitudes, cart: PatientCart) -> physics.RobotPhysics:
    """One physical robot (:func:`dvstear.sim.physics.draw_robot`), drawn once per process."""
    key = (int(robot_seed), repr(magnitudes))
    with _shared_lock:
        hit = _robots.get(key)
        if hit is not None:
            _robots.move_to_end(key)
            return hit
    robot = physics.draw_robot(magnitudes, int(robot_seed), cart, PSM_NAMES)
    with _shared_lock:
        _robots[key] = robot
        while len(_robots) > _SHARED_MAX:
            _robots.popitem(last=False)
    return robot


#: the twin's reported joints are computed along the true trajectories at this rate (the physics'
#: history-dependent parts: hysteresis, the inertial torques) and interpolated between
REPORT_RATE_HZ = 200.0


@dataclass(init=False)
class DVRKTwin:
    """A simulated Si patient cart (setup joints, ECM, PSM1 and PSM3 with Large Needle Drivers).

    ``task`` and ``setup`` may be given by name (a built-in task or task file, a setup A, B, C);
    they are loaded here, so the attributes are always the loaded objects.
    """

    task: TaskDefinition
    setup: Setup
    seed: int
    performer: Performer
    error_model: ErrorModel
    endoscope: EndoscopeConfig
    ecm_moves: tuple[EcmMove, ...]
    epoch_ns: int
    #: ``("touch", arm, [fiducial names])`` replaces the task demonstration by fiducial touches
    script: tuple[str, str, tuple[str, ...]] | None
    #: which physical robot (its joint calibration errors); defaults to ``seed``
    robot_seed: int

    def __init__(
        self,
        task: TaskDefinition | str = "wire-chaser",
        setup: Setup | str = "A",
        seed: int = 0,
        performer: Performer = EXPERT,
        error_model: ErrorModel | None = None,
        endoscope: EndoscopeConfig | None = None,
        ecm_moves: tuple[EcmMove, ...] = (),
        epoch_ns: int = 1_000_000_000,
        script: tuple[str, str, tuple[str, ...]] | None = None,
        robot_seed: int | None = None,
    ) -> None:
        self.task = load_task(task) if isinstance(task, str) else task
        self.setup = load_setup(setup) if isinstance(setup, str) else setup
        self.seed, self.performer = seed, performer
        self.error_model = error_model if error_model is not None else ErrorModel.profile("realistic")
        self.robot_seed = seed if robot_seed is None else int(robot_seed)
        self.endoscope = endoscope if endoscope is not None else EndoscopeConfig()
        em = self.error_model
        if em.focus_drift_rel or em.principal_drift_px or em.stereo_drift_rad or em.stereo_drift_m:
            # this session's optics (error source 5), unless the caller gave the endoscope's own
            rng = np.random.default_rng(_seed_ints("optics", self.robot_seed, self.setup.name, self.seed))
            optics = session_optics(em, rng)
            if self.endoscope.focus_scale == 0.0 and not any(self.endoscope.principal_shift_px):
                self.endoscope = dataclasses.replace(self.endoscope, **optics)  # type: ignore[arg-type]
        self.ecm_moves, self.epoch_ns, self.script = tuple(ecm_moves), int(epoch_ns), script
        self.cart = PatientCart.si_default(PSM_NAMES)
        # the last true poses asked one at a time (:meth:`true_cart_T_ecm`, :meth:`true_cart_T_psm`)
        self._pose_memo: dict[Any, Array] = {}

    @property
    def serials(self) -> dict[str, str]:
        """The arms' "serial numbers": the simulated robot is its robot seed (its error draws)."""
        return {arm: f"twin-{self.robot_seed}" for arm in ("ECM", *self.psm_names)}

    # --- the script and its joint trajectories ---------------------------------------------

    @cached_property
    def _plan_key(self) -> str:
        """What the planned run and trajectories depend on (not the epoch, the endoscope, the ECM moves)."""
        setup = (
            self.setup.name,
            {k: np.asarray(v).tolist() for k, v in self.setup.suj.items()},
            self.setup.cart_T_s.tolist(),
        )
        parts = (
            json.dumps(self.task.raw, sort_keys=True, default=str),
            setup,
            self.seed,
            self.robot_seed,
            # a script replaces the performer's run (:meth:`_make_run`): every performer's twin
            # shares its touch session (the oracle's, once per robot rather than once per trial)
            repr(self.performer) if self.script is None else "",
        )
        return hashlib.sha256(repr((*parts, repr(self.error_model), self.script)).encode()).hexdigest()

    def _shared(self, name: str, make: Callable[[], Any]) -> Any:
        entry = _shared_entry(self._plan_key)
        if name not in entry:
            entry[name] = make()
        return entry[name]

    @cached_property
    def run(self) -> ScriptedRun:
        return self._shared("run", self._make_run)

    def _make_run(self) -> ScriptedRun:
        assert isinstance(self.task, TaskDefinition)
        if self.script is not None:
            kind, arm, names = self.script
            if kind != "touch":
                raise DvstearError(f"unknown twin script {kind!r} (known: touch)")
            em = self.error_model
            return touch_script(
                self.physical_task,  # the operator aims at the fiducials where they really are
                arm,
                list(names),
                self.seed,
                touch_error_m=em.touch_error_m,
                touch_press_m=em.touch_press_m,
                tilt_rad=em.touch_tilt_rad,
                roll_rad=em.touch_roll_rad,
                # the operator turns the instrument as the protocol asks for each touch
                protocol_rolls=touch_rolls(len(names)),
            )
        return script_run(self.task, self.performer, self.seed)

    @property
    def duration_ns(self) -> int:
        return round(self.run.duration_s * 1e9)

    @property
    def end_ns(self) -> int:
        return self.epoch_ns + self.duration_ns

    @property
    def psm_names(self) -> tuple[str, ...]:
        return PSM_NAMES

    def _t_s(self, stamp_ns: int | float) -> float:
        return float(np.clip((stamp_ns - self.epoch_ns) * 1e-9, 0.0, self.run.duration_s))

    @cached_property
    def geometry(self) -> dict[str, InstrumentGeometry]:
        return {name: instrument_geometry(self.cart.psm(name)) for name in PSM_NAMES}

    def _suj_true(self, arm: str) -> Array:
        assert isinstance(self.setup, Setup)
        return self.setup.suj[arm]

    @cached_property
    def cart_T_rcm_true(self) -> dict[str, Array]:
        return {name: self.cart.cart_T_psmrcm(name, self._suj_true(name)) for name in PSM_NAMES}

    @cached_property
    def _plans(self) -> dict[str, _Plan]:
        return self._shared("plans", self._make_plans)

    def _make_plans(self) -> dict[str, _Plan]:
        """IK of the script at PLAN_RATE_HZ, compensating the shaft's sag the way a surgeon's eyes do."""
        assert isinstance(self.setup, Setup)
        run = self.run
        plans = {}
        step = max(1, round(len(run.t_s) / (run.duration_s * PLAN_RATE_HZ)))
        idx = np.unique(np.r_[np.arange(0, len(run.t_s), step), len(run.t_s) - 1])
        t_nodes = np.asarray(run.t_s[idx], dtype=np.float64)
        cached = _plan_cache_read(self._plan_key, t_nodes, PSM_NAMES)
        if cached is not None:
            return {
                name: _Plan(PchipInterpolator(t_nodes, cached[name], axis=0), t_nodes, run.t_s, run.jaw[name])
                for name in PSM_NAMES
            }
        nodes = {}
        for name in PSM_NAMES:
            psm = self.cart.psm(name)
            rcm_T_s = invert(self.cart_T_rcm_true[name]) @ self.setup.cart_T_s
            script = rcm_T_s @ run.s_T_psm[name][idx]
            goals = script.copy()
            q_nodes: Array | None = None
            # the sag seen where the tool is, taken out of the goal (the first pass: none); a few
            # passes make it consistent with the joints that reach the goal
            for sag_pass in range(3):
                if q_nodes is not None:
                    rigid = psm.fk(q_nodes)
                    true_pose = self._complied(name, psm, q_nodes)
                    sag_r = true_pose[:, :3, :3] @ np.transpose(rigid[:, :3, :3], (0, 2, 1))
                    goals = script.copy()
                    goals[:, :3, :3] = np.transpose(sag_r, (0, 2, 1)) @ script[:, :3, :3]
                    goals[:, :3, 3] = script[:, :3, 3] - (true_pose[:, :3, 3] - rigid[:, :3, 3])
                try:
                    q_nodes = psm_ik_track(psm, goals, q_guess=q_nodes)  # then from the last pass's joints
                except DvstearError as exc:
                    at = getattr(exc, "node", None)
                    when = f"at t = {run.t_s[idx[at]]:.2f} s " if at is not None else ""
                    raise DvstearError(
                        f"setup {self.setup.name}: {name} cannot follow the {run.task.name} script {when}"
                        f"(pass {sag_pass + 1} of the sag's compensation: {exc})"
                    ) from exc
            assert q_nodes is not None
            # PCHIP: smooth, and exactly still where the script holds still (no spline ringing)
            plans[name] = _Plan(PchipInterpolator(t_nodes, q_nodes, axis=0), t_nodes, run.t_s, run.jaw[name])
            nodes[name] = q_nodes
        _plan_cache_write(self._plan_key, t_nodes, nodes)
        return plans

    def _complied(self, name: str, psm: PSMKinematics, q: Array) -> Array:
        """True tool pose in the RCM frame (:meth:`dvstear.sim.physics.ArmPhysics.true_pose`)."""
        return np.asarray(self.robot_physics.psm[name].true_pose(q, self.gravity_rcm(name)))

    @cached_property
    def physical_task(self) -> TaskDefinition:
        """The task as it stands on the table (:mod:`dvstear.sim.errors`, source 4): what the camera
        sees and the operator touches. The pipeline gets :attr:`task`, the task file."""
        assert isinstance(self.task, TaskDefinition)
        return built_task(self.task, self.error_model, np.random.default_rng(_seed_ints("build", self.robot_seed)))

    @cached_property
    def robot_physics(self) -> physics.RobotPhysics:
        """This robot's mechanics (:mod:`dvstear.sim.physics`), drawn per ``robot_seed``: an ablation
        profile gives the same robot with some sources off."""
        return robot_physics(self.robot_seed, self.error_model.magnitudes, self.cart)

    def gravity_rcm(self, arm: str) -> Array:
        """Gravity's direction in the arm's base (RCM) frame (the true setup joints)."""
        base = self.cart_T_rcm_true[arm] if arm != "ECM" else self._cart_T_ecm_base_true
        return base[:3, :3].T @ GRAVITY_CART

    @cached_property
    def _cart_T_ecm_base_true(self) -> Array:
        """The ECM's base (RCM) frame in the cart frame: the true setup joints (fixed for the run)."""
        return self.cart.suj["ECM"].fk(self._suj_true("ECM"))

    @cached_property
    def _reported_offsets(self) -> dict[str, tuple[Array, Array, Array]]:
        return self._shared("reported_offsets", self._make_reported_offsets)

    def _make_reported_offsets(self) -> dict[str, tuple[Array, Array, Array]]:
        """Per PSM: (times s, (N, 6) reported minus true joints, (N,) reported minus true jaw) at
        :data:`REPORT_RATE_HZ` over the run, from the physics along the true trajectory."""
        t = np.arange(0.0, self.run.duration_s + 1.0 / REPORT_RATE_HZ, 1.0 / REPORT_RATE_HZ)
        # (kept on disk beside the plans: a run's physics, a second, in every process on this plan)
        key = f"psm offsets {self._plan_key}"
        cached = _offsets_cache_read(key, t, {n: 7 for n in PSM_NAMES})
        if cached is not None:
            return {
                name: (t, np.ascontiguousarray(cached[name][:, :6]), cached[name][:, 6].copy()) for name in PSM_NAMES
            }
        out = {}
        for name in PSM_NAMES:
            plan = self._plans[name]
            q = np.asarray(plan.spline(np.clip(t, 0.0, self.run.duration_s)))
            jaw = np.interp(t, plan.jaw_t, plan.jaw)
            rep, jaw_rep = self.robot_physics.psm[name].reported_joints_and_jaw(t, q, self.gravity_rcm(name), 0.0, jaw)
            out[name] = (t, rep - q, (jaw_rep - jaw) if jaw_rep is not None else np.zeros_like(t))
        _offsets_cache_write(key, t, {name: np.column_stack([dq, dj]) for name, (_t, dq, dj) in out.items()})
        return out

    @cached_property
    def _ecm_reported_offsets(self) -> tuple[Array, Array]:
        # the same for every twin of this plan with these endoscope moves (the epoch cancels: the
        # joints are asked at the epoch plus the grid's times)
        return self._shared(f"ecm_reported_offsets {self._ecm_joints_key}", self._make_ecm_reported_offsets)

    @property
    def _ecm_joints_key(self) -> str:
        """What the true ECM joints depend on besides the plan's key: the setup's ECM joints (a setup
        file may change them alone) and the operator's endoscope moves."""
        assert isinstance(self.setup, Setup)
        return f"{np.asarray(self.setup.ecm_joints, dtype=np.float64).tolist()!r} {self.ecm_moves!r}"

    def _make_ecm_reported_offsets(self) -> tuple[Array, Array]:
        """(times s, (N, 4) reported minus true ECM joints) over the run and every endoscope move."""
        lo = min([0.0, *(m.t_s for m in self.ecm_moves)]) - 1.0
        hi = max([self.run.duration_s, *(m.t_s + m.duration_s for m in self.ecm_moves)]) + 1.0
        t = np.arange(lo, hi, 1.0 / REPORT_RATE_HZ)
        key = f"ecm offsets {self._plan_key} {self._ecm_joints_key}"
        cached = _offsets_cache_read(key, t, {"ECM": 4})
        if cached is not None:
            return t, cached["ECM"]
        q = self._true_ecm_joints_many(self.epoch_ns + np.round(t * 1e9).astype(np.int64))
        rep = self.robot_physics.ecm.reported_joints(t, q, self.gravity_rcm("ECM"))
        _offsets_cache_write(key, t, {"ECM": rep - q})
        return t, rep - q

    def capture_ns(self, stamp_ns: int) -> int:
        """When the scene of the video frame stamped ``stamp_ns`` was imaged (error model 9)."""
        em = self.error_model
        if em.video_latency_ns == 0 and em.video_jitter_ns == 0:
            return int(stamp_ns)
        jitter = 0
        if em.video_jitter_ns > 0:
            jitter = int(
                np.random.default_rng(_seed_ints("video", self.seed, int(stamp_ns))).integers(em.video_jitter_ns)
            )
        return int(stamp_ns) - em.video_latency_ns - jitter

    # --- true state ------------------------------------------------------------------------

    def true_psm_joints(self, name: str, stamp_ns: int) -> tuple[Array, float]:
        """(6 joint values, jaw angle) of a PSM at ``stamp_ns`` (truth)."""
        plan = self._plans[name]
        t = self._t_s(stamp_ns)
        return np.asarray(plan.spline(t)), float(np.interp(t, plan.jaw_t, plan.jaw))

    def true_ecm_joints(self, stamp_ns: int) -> Array:
        return self._true_ecm_joints_many(np.array([stamp_ns], dtype=np.int64))[0]

    def _true_ecm_joints_many(self, stamps_ns: ArrayLike) -> Array:
        """(N, 4) true ECM joints: the setup's, plus the operator's moves."""
        assert isinstance(self.setup, Setup)
        t = (np.asarray(stamps_ns, dtype=np.int64).reshape(-1) - self.epoch_ns) * 1e-9  # exact in int64 first
        q = np.broadcast_to(self.setup.ecm_joints, (t.size, 4)).copy()
        for move in self.ecm_moves:
            q += np.asarray(move.delta)[None, :] * min_jerk((t - move.t_s) / move.duration_s)[:, None]
        return q

    def true_cart_T_ecm(self, stamp_ns: int) -> Array:
        """Where the endoscope's tip really is: the true setup joints and the ECM's physics."""
        # the ECM's pose is a function of its joints alone, and they stand still between the
        # operator's moves: the renderer and the truth ask it at every frame and sample
        q = self._true_ecm_joints_many(np.array([stamp_ns], dtype=np.int64))
        key = q.tobytes()
        pose = self._pose_memo.get(key)
        if pose is None:
            pose = self._cart_T_ecm_true(q)[0]
            self._remember(key, pose)
            return pose
        return pose.copy()

    def true_cart_T_ecm_many(self, stamps_ns: ArrayLike) -> Array:
        """:meth:`true_cart_T_ecm` at many stamps (N,) at once: (N, 4, 4)."""
        return self._cart_T_ecm_true(self._true_ecm_joints_many(stamps_ns))

    def _cart_T_ecm_true(self, q: Array) -> Array:
        """(N, 4, 4) true endoscope tips for true ECM joints (N, 4): the setup joints, the physics."""
        return self._cart_T_ecm_base_true @ np.asarray(self.robot_physics.ecm.true_pose(q, self.gravity_rcm("ECM")))

    def true_cart_T_psm(self, name: str, stamp_ns: int) -> Array:
        # asked again for the same stamp by what the tool holds (the ring, a marker)
        key = (name, int(stamp_ns), self.epoch_ns)
        pose = self._pose_memo.get(key)
        if pose is None:
            pose = self.true_cart_T_psm_many(name, np.array([stamp_ns], dtype=np.int64))[0]
            self._remember(key, pose)
            return pose
        return pose.copy()

    def _remember(self, key: Any, pose: Array) -> None:
        memo = self._pose_memo
        if len(memo) >= 32:
            try:
                del memo[next(iter(memo))]  # the oldest (dicts keep their order)
            except (KeyError, RuntimeError, StopIteration):  # another thread (the renderer, the sensor) got there first
                memo.clear()
        memo[key] = pose.copy()

    def true_cart_T_psm_many(self, name: str, stamps_ns: ArrayLike) -> Array:
        """:meth:`true_cart_T_psm` at many stamps (N,) at once: (N, 4, 4)."""
        dt = (np.asarray(stamps_ns, dtype=np.int64).reshape(-1) - self.epoch_ns) * 1e-9
        q = np.asarray(self._plans[name].spline(np.clip(dt, 0.0, self.run.duration_s))).reshape(-1, 6)
        return self.cart_T_rcm_true[name] @ self._complied(name, self.cart.psm(name), q)

    def object_pose_s(self, obj: str, stamp_ns: int) -> Array:
        """``s_T_obj`` of a task object (ring, bead) at ``stamp_ns``: held objects follow the true tool."""
        assert isinstance(self.setup, Setup)
        t = self._t_s(stamp_ns)
        phase = [p for p in self.run.objects[obj] if p.t_s <= t + 1e-12][-1]
        if phase.mode == "fixed":
            return phase.pose
        assert phase.arm is not None
        return invert(self.setup.cart_T_s) @ self.true_cart_T_psm(phase.arm, stamp_ns) @ phase.pose

    def ring_clearance_m(self, stamp_ns: int) -> float | None:
        """Gap between ring and wire (m, negative when touching); None for tasks without a wire, or a
        script without the ring (a touch session: the ring stays off the wire)."""
        assert isinstance(self.task, TaskDefinition)
        if self.task.wire_chaser is None or "ring" not in self.run.objects:
            return None
        return ring_wire_clearance(self.object_pose_s("ring", stamp_ns), self.task.wire_chaser)

    def in_contact(self, stamp_ns: int) -> bool:
        gap = self.ring_clearance_m(stamp_ns)
        return gap is not None and gap <= 0.0

    def in_contact_many(self, stamps_ns: ArrayLike) -> NDArray[np.bool_]:
        """:meth:`in_contact` at many stamps (N,) at once (the collision sensor's 100 Hz ticks)."""
        assert isinstance(self.task, TaskDefinition) and isinstance(self.setup, Setup)
        st = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        wire = self.task.wire_chaser
        if wire is None or "ring" not in self.run.objects:
            return np.zeros(st.size, dtype=bool)
        phases = self.run.objects["ring"]
        t = np.clip((st - self.epoch_ns) * 1e-9, 0.0, self.run.duration_s)
        which = np.searchsorted([p.t_s for p in phases], t + 1e-12, side="right") - 1
        poses = np.empty((st.size, 4, 4))
        s_T_cart = invert(self.setup.cart_T_s)
        for k in np.unique(which):
            sel = which == k
            phase = phases[max(int(k), 0)]
            if phase.mode == "fixed":
                poses[sel] = phase.pose
            else:
                assert phase.arm is not None
                poses[sel] = s_T_cart @ self.true_cart_T_psm_many(phase.arm, st[sel]) @ phase.pose
        return ring_wire_contacts(poses, wire)

    # --- reported state (what the console publishes) -----------------------------------------

    @cached_property
    def suj_offsets(self) -> dict[str, Array]:
        """The setup joints' potentiometer offsets per arm: one draw per robot, setup and session
        (:func:`dvstear.sim.physics.draw_setup_joint_errors`), shared by everything done in that
        session (the touches, the hand-eye tour, the recording): twins of the same ``robot_seed``,
        setup and ``seed``."""
        assert isinstance(self.setup, Setup)
        return physics.draw_setup_joint_errors(
            self.error_model.magnitudes, self.robot_seed, self.setup.name, self.seed, self.cart
        )

    @cached_property
    def _cart_T_rcm_reported(self) -> dict[str, Array]:
        return {n: self.cart.cart_T_psmrcm(n, self._suj_true(n) + self.suj_offsets[n]) for n in PSM_NAMES}

    def _noise(self, *key: object) -> np.random.Generator:
        return np.random.default_rng(_seed_ints("noise", self.seed, *key))

    def _sample_noise(self, arm: str, samples: NDArray[np.int64], width: int) -> Array:
        """Standard normal draws (N, ``width``) for the numbered samples of ``arm``: a pure function
        of (seed, arm, sample), drawn a block of :data:`NOISE_BLOCK` samples at a time (a generator
        per sample cost more than the rest of a message)."""
        blocks: dict[tuple[str, int], Array] = self.__dict__.setdefault("_noise_blocks", {})
        out = np.empty((samples.size, width))
        for b in np.unique(samples // NOISE_BLOCK):
            key = (arm, int(b))
            block = blocks.get(key)
            if block is None:
                if len(blocks) > 64:
                    blocks.clear()
                block = blocks[key] = self._noise(arm, "block", int(b)).normal(0.0, 1.0, (NOISE_BLOCK, width))
            sel = samples // NOISE_BLOCK == b
            out[sel] = block[samples[sel] % NOISE_BLOCK]
        return out

    def _reported_ecm_joints_many(self, stamps_ns: NDArray[np.int64], samples: NDArray[np.int64]) -> Array:
        em = self.error_model
        at = stamps_ns - em.latency_ns
        scale = np.array([em.joint_noise_rad, em.joint_noise_rad, em.joint_noise_m, em.joint_noise_rad])
        return (
            self._true_ecm_joints_many(at)
            + self._ecm_joint_error_many(at)
            + self._sample_noise("ECM", samples, 4) * scale
        )

    def reported_ecm_joints(self, stamp_ns: int, sample: int) -> Array:
        """The ECM's reported joints of sample ``sample`` at ``stamp_ns`` (truth, physics, noise)."""
        return self._reported_ecm_joints_many(np.array([stamp_ns], np.int64), np.array([sample], np.int64))[0]

    def _ecm_joint_error_many(self, stamps_ns: ArrayLike) -> Array:
        t, d = self._ecm_reported_offsets
        return _offsets_at(t, d, (np.asarray(stamps_ns, np.int64) - self.epoch_ns) * 1e-9)

    def ecm_joint_error(self, stamp_ns: int) -> Array:
        """Reported minus true ECM joints at ``stamp_ns`` from the ECM's physics (noise aside)."""
        return self._ecm_joint_error_many(np.array([stamp_ns], np.int64))[0]

    def reported_cart_T_ecm(self, q_ecm_reported: Array) -> Array:
        """``cart_T_ecm`` of reported ECM joints (4,) or (N, 4)."""
        return self._cart_T_ecm_base_reported @ self.cart.ecm.fk(q_ecm_reported)

    @cached_property
    def _cart_T_ecm_base_reported(self) -> Array:
        """The ECM's setup joints as reported (fixed for the run): :meth:`PatientCart.cart_T_ecm`'s first factor."""
        return self.cart.suj["ECM"].fk(self._suj_true("ECM") + self.suj_offsets["ECM"])

    def reported_arms(self, stamps_ns: ArrayLike, samples: ArrayLike) -> dict[str, list[ArmState]]:
        """The console's messages of every arm (``ECM``, ``PSM1``, ``PSM3``) at many ticks at once.

        ``samples`` number the messages (they seed the noise, so the same sample is always the
        same, whichever batch it was computed in). Equal to :meth:`reported_arm` tick by tick.
        """
        em = self.error_model
        st = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        k = np.asarray(samples, dtype=np.int64).reshape(-1)
        q_ecm = self._reported_ecm_joints_many(st, k)
        cart_T_ecm = np.asarray(self.reported_cart_T_ecm(q_ecm)).reshape(-1, 4, 4)
        out = {"ECM": [ArmState("ECM", int(s), cart_T_ecm[i], ECM_JOINTS, q_ecm[i], None) for i, s in enumerate(st)]}
        ecm_T_cart = invert(cart_T_ecm)
        at = st - em.latency_ns
        t_s = np.clip((at - self.epoch_ns) * 1e-9, 0.0, self.run.duration_s)
        joint_scale = np.array([em.joint_noise_rad, em.joint_noise_rad, em.joint_noise_m, *([em.joint_noise_rad] * 3)])
        for arm in PSM_NAMES:
            plan = self._plans[arm]
            q = np.asarray(plan.spline(t_s)).reshape(-1, 6)
            jaw = np.interp(t_s, plan.jaw_t, plan.jaw)
            noise = self._sample_noise(arm, k, 7)
            t, d, d_jaw = self._reported_offsets[arm]
            q_rep = q + _offsets_at(t, d, t_s) + noise[:, :6] * joint_scale
            jaw_rep = jaw + _offsets_at(t, d_jaw[:, None], t_s)[:, 0] + noise[:, 6] * em.jaw_noise_rad
            ecm_T_psm = (
                ecm_T_cart @ self._cart_T_rcm_reported[arm] @ np.asarray(self.cart.psm(arm).fk(q_rep)).reshape(-1, 4, 4)
            )
            out[arm] = [
                ArmState(arm, int(s), ecm_T_psm[i], PSM_JOINTS, q_rep[i], float(jaw_rep[i])) for i, s in enumerate(st)
            ]
        return out

    def reported_arm(self, arm: str, stamp_ns: int, sample: int) -> ArmState:
        """The console's message for ``arm`` (``ECM``, ``PSM1``, ``PSM3``) at ``stamp_ns``.

        ``sample`` numbers the message (it seeds the noise, so the same sample is always the same).
        """
        if arm != "ECM" and arm not in PSM_NAMES:
            raise DvstearError(f"the twin has no arm {arm} (has ECM, {', '.join(PSM_NAMES)})")
        cached = self.__dict__.get("_tick")
        if cached is None or cached[0] != (stamp_ns, sample):  # one tick's messages come together
            cached = ((stamp_ns, sample), self.reported_arms([stamp_ns], [sample]))
            self.__dict__["_tick"] = cached
        return cached[1][arm][0]

    def button_events(self) -> list[ButtonEvent]:
        """The console's button timeline for the whole run, in stamp order."""
        events = [ButtonEvent("operator_present", self.epoch_ns, 1)]
        for on, off in self.run.clutch:
            events += [
                ButtonEvent("clutch", self.epoch_ns + int(on * 1e9), 1),
                ButtonEvent("clutch", self.epoch_ns + int(off * 1e9), 0),
            ]
        for tap in self.run.camera_taps:
            a = self.epoch_ns + int(tap * 1e9)
            # a quick press: the console publishes pressed (1), quick tap (2), released (0)
            events += [
                ButtonEvent("camera", a, 1),
                ButtonEvent("camera", a + 150_000_000, 2),
                ButtonEvent("camera", a + 150_000_001, 0),
            ]
        for move in self.ecm_moves:
            a = self.epoch_ns + int((move.t_s - 0.2) * 1e9)
            b = self.epoch_ns + int((move.t_s + move.duration_s + 0.2) * 1e9)
            events += [ButtonEvent("camera", a, 1), ButtonEvent("camera", b, 0)]
        events.append(ButtonEvent("operator_present", self.end_ns, 0))
        return sorted(events, key=lambda e: e.stamp_ns)

    def describe(self) -> dict[str, Any]:
        """What rebuilds this twin (:meth:`from_description`): kept in recordings made on it, so that
        an evaluation can compare them with the truth of the very run they recorded."""
        assert isinstance(self.setup, Setup) and isinstance(self.task, TaskDefinition)
        return {
            "task": self.task.name,
            "setup": self.setup.name,
            "seed": self.seed,
            "robot_seed": self.robot_seed,
            "performer": self.performer.name,
            "errors": self.error_model.name,
            "epoch_ns": self.epoch_ns,
            "ecm_moves": [[m.t_s, m.duration_s, list(m.delta)] for m in self.ecm_moves],
            "script": list(self.script) if self.script else None,
            "resolution": [self.endoscope.width, self.endoscope.height],
        }

    @staticmethod
    def from_description(doc: dict[str, Any], task: TaskDefinition | None = None) -> DVRKTwin:
        """The twin :meth:`describe` described (``task``: the recorded task, if not a built-in one)."""
        from dvstear.sim.expert import NOVICE

        try:
            script = doc.get("script")
            return DVRKTwin(
                task=task if task is not None else str(doc["task"]),
                setup=str(doc["setup"]),
                seed=int(doc["seed"]),
                performer=NOVICE if doc.get("performer") == "novice" else EXPERT,
                error_model=ErrorModel.profile(str(doc["errors"])),
                endoscope=EndoscopeConfig(width=int(doc["resolution"][0]), height=int(doc["resolution"][1])),
                ecm_moves=tuple(
                    EcmMove(float(t), float(d), (float(dq[0]), float(dq[1]), float(dq[2]), float(dq[3])))
                    for t, d, dq in doc["ecm_moves"]
                ),
                epoch_ns=int(doc["epoch_ns"]),
                script=(str(script[0]), str(script[1]), tuple(script[2])) if script else None,
                robot_seed=int(doc["robot_seed"]),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise DvstearError(f"the twin's description is incomplete or malformed ({exc})") from exc

    def evaluation(self) -> TwinTruth:
        """Ground truth, for accuracy evaluation only (never for the pipeline)."""
        return TwinTruth(self)


class TwinTruth:
    """The twin's ground truth: the evaluation interface. Poses follow the ``a_T_b`` convention."""

    def __init__(self, twin: DVRKTwin) -> None:
        self._twin = twin
        assert isinstance(twin.setup, Setup)
        self.cart_T_s = twin.setup.cart_T_s.copy()
        self.ecm_T_lc = twin.endoscope.ecm_T_lc()
        self.ecm_T_rc = twin.endoscope.ecm_T_rc()
        self.stereo = twin.endoscope.stereo()
        self.suj_offsets = {k: v.copy() for k, v in twin.suj_offsets.items()}
        self.robot_physics = twin.robot_physics
        self.error_model = twin.error_model

    def capture_ns(self, video_stamp_ns: int) -> int:
        """When the scene of a video frame was imaged (its stamp minus the video latency)."""
        return self._twin.capture_ns(video_stamp_ns)

    def cart_T_ecm(self, stamp_ns: int) -> Array:
        return self._twin.true_cart_T_ecm(stamp_ns)

    def lc_T_s(self, stamp_ns: int) -> Array:
        return invert(self.ecm_T_lc) @ invert(self.cart_T_ecm(stamp_ns)) @ self.cart_T_s

    def rc_T_s(self, stamp_ns: int) -> Array:
        return invert(self.ecm_T_rc) @ invert(self.cart_T_ecm(stamp_ns)) @ self.cart_T_s

    def ecm_T_psm(self, name: str, stamp_ns: int) -> Array:
        return invert(self.cart_T_ecm(stamp_ns)) @ self._twin.true_cart_T_psm(name, stamp_ns)

    def ecm_T_psm_many(self, name: str, stamps_ns: ArrayLike) -> Array:
        """:meth:`ecm_T_psm` at many stamps at once: (N, 4, 4)."""
        return invert(self._twin.true_cart_T_ecm_many(stamps_ns)) @ self._twin.true_cart_T_psm_many(name, stamps_ns)

    def s_T_psm(self, name: str, stamp_ns: int) -> Array:
        return invert(self.cart_T_s) @ self._twin.true_cart_T_psm(name, stamp_ns)

    def s_T_psm_many(self, name: str, stamps_ns: ArrayLike) -> Array:
        """:meth:`s_T_psm` at many stamps at once: (N, 4, 4)."""
        return invert(self.cart_T_s) @ self._twin.true_cart_T_psm_many(name, stamps_ns)

    def psm_joints(self, name: str, stamp_ns: int) -> tuple[Array, float]:
        return self._twin.true_psm_joints(name, stamp_ns)

    def s_p_rcm(self, name: str) -> Array:
        """Where the arm's remote centre of motion really is, in the task frame (its nominal pivot;
        the pivot's small wobble with the arm's pose is the error model's ``rcm_wobble_m``)."""
        return (invert(self.cart_T_s) @ self._twin.cart_T_rcm_true[name])[:3, 3]

    def ecm_joints(self, stamp_ns: int) -> Array:
        return self._twin.true_ecm_joints(stamp_ns)

    def object_pose_s(self, obj: str, stamp_ns: int) -> Array:
        return self._twin.object_pose_s(obj, stamp_ns)

    def in_contact(self, stamp_ns: int) -> bool:
        return self._twin.in_contact(stamp_ns)

    def in_contact_many(self, stamps_ns: ArrayLike) -> NDArray[np.bool_]:
        """:meth:`in_contact` at many stamps at once."""
        return self._twin.in_contact_many(stamps_ns)
