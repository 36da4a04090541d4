"""Tests of the twin's error physics (dvstear.sim.physics).

Tolerances: 1e-12 (m, rad) where a quantity must be exact (the "none" profile, unchanged arms),
1e-9 where a source must leave a quantity alone (float round-off of a coupling and its inverse).
Realism bounds come from dvrk-errors.md (tracked Classic PSM: 2.18 mm mean after the rigid fit).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from dvstear.kinematics.cart import PatientCart
from dvstear.sim import physics as ph
from dvstear.sim.physics import (
    PROFILES,
    SOURCES,
    Magnitudes,
    PhysicsError,
    draw_robot,
    draw_setup_joint_errors,
    tracker_protocol_poses,
    tracker_protocol_residual,
)

PSMS = ("PSM1", "PSM3")
ARM_SIDE_SOURCES = ("geometry", "gear_ratio", "rcm", "compliance")
# source -> (changes the true pose, changes the reported joints) of a PSM
EXPECTED = {
    "geometry": (True, False),
    "joint_offsets": (False, True),
    "gear_ratio": (False, True),
    "wrist_coupling": (False, True),
    "cable_stretch": (False, True),
    "hysteresis": (False, True),
    "compliance": (True, False),
    "rcm": (True, False),
    "instrument": (True, False),
    "setup_joints": (False, False),
}


@pytest.fixture(scope="module")
def cart() -> PatientCart:
    return PatientCart.si_default(PSMS)


def robot(cart: PatientCart, profile: str = "realistic", seed: int = 0) -> ph.RobotPhysics:
    return draw_robot(Magnitudes.profile(profile), seed, cart, PSMS)


def trajectory(kind: str, seconds: float = 6.0, rate: float = 200.0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth trajectory inside the joint limits (t, q)."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    if kind == "PSM":
        q = np.column_stack(
            [
                0.3 * np.sin(0.9 * t),
                0.25 * np.sin(0.7 * t + 1.0),
                0.12 + 0.04 * np.sin(0.5 * t),
                1.2 * np.sin(1.1 * t),
                0.8 * np.sin(1.3 * t + 0.4),
                0.7 * np.sin(1.7 * t + 1.0),
            ]
        )
    else:
        q = np.column_stack(
            [0.3 * np.sin(0.9 * t), 0.25 * np.sin(0.7 * t + 1.0), 0.1 + 0.04 * np.sin(0.5 * t), 0.6 * np.sin(t)]
        )
    return t, q


# --- profiles and magnitudes -----------------------------------------------------------------


def test_sources_partition_the_magnitudes() -> None:
    names = [f for f in Magnitudes.__dataclass_fields__ if f != "name"]
    listed = [f for fs in SOURCES.values() for f in fs]
    assert sorted(listed) == sorted(names)  # every field in exactly one source
    assert set(SOURCES) == set(EXPECTED)
    assert PROFILES == ("none", "rigid", "realistic")


def test_profiles_switch_sources_on_and_off() -> None:
    real = Magnitudes.profile("realistic")
    assert real == Magnitudes()
    fields = [f for f in Magnitudes.__dataclass_fields__ if f != "name"]
    assert all(getattr(Magnitudes.profile("none"), f) == 0.0 for f in fields)
    rigid = Magnitudes.profile("rigid")
    assert {f for f in fields if getattr(rigid, f) != 0.0} == set(SOURCES["setup_joints"])
    for source, own in SOURCES.items():
        only = Magnitudes.profile(f"only:{source}")
        without = Magnitudes.profile(f"without:{source}")
        assert only.name == f"only:{source}"
        for f in fields:
            assert getattr(only, f) == (getattr(real, f) if f in own else 0.0)
            assert getattr(without, f) == (0.0 if f in own else getattr(real, f))
    with pytest.raises(PhysicsError, match="unknown profile"):
        Magnitudes.profile("perfect")
    with pytest.raises(PhysicsError, match="unknown error source"):
        Magnitudes.profile("only:thermal")


def test_describe_is_json_and_cites_every_field() -> None:
    desc = Magnitudes().describe()
    json.dumps(desc)
    assert desc["name"] == "realistic"
    for name, info in desc["fields"].items():
        assert info["unit"] and info["source"] in SOURCES, name
        assert "UNVERIFIED" in info["cite"] or "dvrk-errors.md" in info["cite"], name


# --- exactness, determinism, ablations ---------------------------------------------------------


def test_none_profile_is_exact(cart: PatientCart) -> None:
    rob = robot(cart, "none", seed=3)
    for arm in (*rob.psm.values(), rob.ecm):
        t, q = trajectory(arm.kind)
        g = arm.gravity_base_default
        assert np.array_equal(arm.true_pose(q, g, load_kg=0.4), arm.nominal.fk(q))
        assert np.array_equal(arm.true_pose(q[7], g), arm.nominal.fk(q[7]))
        assert np.array_equal(arm.reported_joints(t, q, g, 0.4), q)
    _, jaw = rob.psm["PSM1"].reported_joints_and_jaw(*trajectory("PSM"), [0, 0, -1.0], jaw=np.full(1200, 0.3))
    assert np.array_equal(jaw, np.full(1200, 0.3))
    offsets = draw_setup_joint_errors(Magnitudes.profile("none"), 3, "A", 0, cart)
    assert all(np.array_equal(v, np.zeros_like(v)) for v in offsets.values())


def test_rigid_profile_moves_only_the_setup_joints(cart: PatientCart) -> None:
    rob = robot(cart, "rigid", seed=1)
    t, q = trajectory("PSM")
    arm = rob.psm["PSM3"]
    assert np.array_equal(arm.true_pose(q, arm.gravity_base_default), arm.nominal.fk(q))
    assert np.array_equal(arm.reported_joints(t, q, arm.gravity_base_default), q)
    offsets = draw_setup_joint_errors(Magnitudes.profile("rigid"), 1, "A", 0, cart)
    assert all(np.all(v != 0.0) for v in offsets.values())


def test_deterministic_per_seed(cart: PatientCart) -> None:
    a, b, c = robot(cart, seed=5), robot(cart, seed=5), robot(cart, seed=6)
    for name in ("PSM1", "ECM"):
        t, q = trajectory(a.arm(name).kind, seconds=2.0)
        g = a.arm(name).gravity_base_default
        assert np.array_equal(a.arm(name).true_pose(q, g), b.arm(name).true_pose(q, g))
        assert np.array_equal(a.arm(name).reported_joints(t, q, g), b.arm(name).reported_joints(t, q, g))
        assert not np.allclose(a.arm(name).true_pose(q, g), c.arm(name).true_pose(q, g), atol=1e-6)
    s1 = draw_setup_joint_errors(Magnitudes(), 5, "B", 2, cart)
    s2 = draw_setup_joint_errors(Magnitudes(), 5, "B", 2, cart)
    assert all(np.array_equal(s1[k], s2[k]) for k in s1)


@pytest.mark.parametrize("source", sorted(SOURCES))
def test_ablation_draws_the_same_robot(cart: PatientCart, source: str) -> None:
    real, only, without = robot(cart, seed=2), robot(cart, f"only:{source}", 2), robot(cart, f"without:{source}", 2)
    for name in ("PSM1", "PSM3", "ECM"):
        p_real, p_only, p_without = (r.arm(name).params.by_source for r in (real, only, without))
        for other, values in p_real.items():
            for key, value in values.items():
                if other == source:
                    np.testing.assert_array_equal(p_only[other][key], value)
                    assert not np.any(p_without[other][key])
                else:
                    np.testing.assert_array_equal(p_without[other][key], value)
                    assert not np.any(p_only[other][key])


@pytest.mark.parametrize("source", sorted(SOURCES))
def test_each_source_alone_changes_what_it_should(cart: PatientCart, source: str) -> None:
    rob, ref = robot(cart, f"only:{source}", 4), robot(cart, "none", 4)
    pose_expected, rep_expected = EXPECTED[source]
    for name in ("PSM1", "ECM"):
        arm, nominal = rob.arm(name), ref.arm(name)
        t, q = trajectory(arm.kind)
        g = arm.gravity_base_default
        d_pose = np.abs(arm.true_pose(q, g, 0.2) - nominal.true_pose(q, g, 0.2)).max()
        d_rep = np.abs(arm.reported_joints(t, q, g, 0.2) - q).max()
        if name == "ECM" and source == "wrist_coupling":
            assert d_pose == 0.0 and d_rep == 0.0  # the ECM has no wrist
            continue
        assert (d_pose > 1e-9) == pose_expected, (name, d_pose)
        assert (d_rep > 1e-9) == rep_expected, (name, d_rep)
    offsets = draw_setup_joint_errors(Magnitudes.profile(f"only:{source}"), 4, "A", 0, cart)
    assert any(np.any(v != 0.0) for v in offsets.values()) == (source == "setup_joints")


# --- physical sanity ---------------------------------------------------------------------------


def test_hysteresis_loops_are_closed_history_dependent_and_rate_independent(cart: PatientCart) -> None:
    arm = robot(cart, "only:hysteresis", 7).psm["PSM1"]
    rate, period, cycles = 200.0, 2.0, 4
    t = np.arange(0.0, cycles * period, 1.0 / rate)
    q = np.tile([0.1, -0.1, 0.12, 0.3, 0.0, 0.2], (t.size, 1))
    q[:, 4] = 1.0 * np.sin(2 * np.pi * t / period)  # wrist pitch over most of its range
    g = arm.gravity_base_default
    err = arm.reported_joints(t, q, g) - q
    n = int(period * rate)
    # closed: after the first cycle every cycle repeats the same loop
    np.testing.assert_allclose(err[n : 2 * n], err[2 * n : 3 * n], atol=1e-12)
    np.testing.assert_allclose(err[2 * n : 3 * n], err[3 * n : 4 * n], atol=1e-12)
    # history: at q = 0 going up and going down the error differs by about twice the half-width
    up, down = 2 * n, 2 * n + n // 2  # sin crosses zero upwards at 0, downwards at half a period
    h = arm.params.hyst_h[4] * arm.params.coupling_nom[1, 1]
    gap = abs(err[up, 4] - err[down, 4])
    assert 1.0 * h < gap < 2.2 * h
    assert np.all(np.abs(err[:, 4]) <= 1.2 * h)
    # the same path twice as slowly gives the same errors (rate-independent friction)
    slow = arm.reported_joints(2.0 * t, q, g) - q
    np.testing.assert_allclose(slow, err, atol=1e-12)
    # the other joints move with the coupling, not on their own: yaw follows the pitch disk
    assert np.ptp(err[n:, 5]) > 0.1 * h and np.ptp(err[n:, 0]) < 1e-12


def _static(arm: ph.ArmPhysics, q: np.ndarray, seconds: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, seconds, 1.0 / 200.0)
    return t, np.tile(q, (t.size, 1))


def test_cable_stretch_follows_gravity_load_and_grip(cart: PatientCart) -> None:
    arm = robot(cart, "only:cable_stretch", 3).psm["PSM1"]
    g = arm.gravity_base_default
    q0 = np.array([0.2, -0.3, 0.15, 0.4, 0.3, -0.2])
    t, q = _static(arm, q0)
    errs = [np.abs(arm.reported_joints(t, q, g, load)[-1] - q0).sum() for load in (0.0, 0.3, 0.6)]
    assert errs[0] < errs[1] < errs[2]
    # a load at the tip makes the motors lead against gravity: the reported tip rises
    rep = arm.reported_joints(t, q, g, 0.3)[-1]
    rep_heavy = arm.reported_joints(t, q, g, 0.6)[-1]
    assert (arm.nominal.fk(rep)[:3, 3] - arm.nominal.fk(rep_heavy)[:3, 3]) @ g > 1e-5
    other = np.array([0.0, -1.0, 0.0])
    assert np.abs(arm.reported_joints(t, q, other, 0.3)[-1] - rep).max() > 1e-5
    assert np.abs(arm.reported_joints(t, q, np.zeros(3), 0.0) - q).max() < 1e-12
    # a grip (jaw commanded below 0) reads as a negative jaw and moves the reported yaw
    _, jaw_free = arm.reported_joints_and_jaw(t, q, g, jaw=np.full(t.size, 0.3))
    rep_grip, jaw_grip = arm.reported_joints_and_jaw(t, q, g, jaw=np.full(t.size, -0.2))
    np.testing.assert_allclose(jaw_free, 0.3, atol=1e-9)
    assert jaw_grip[-1] < -0.01
    assert abs(rep_grip[-1, 5] - arm.reported_joints(t, q, g)[-1, 5]) > 1e-6
    # accelerations stretch the cables too
    t2, q2 = trajectory("PSM", seconds=3.0)
    fast = arm.reported_joints(t2 / 3.0, q2, np.zeros(3)) - q2
    assert np.abs(fast[:, :3]).max() > 1e-6


@pytest.mark.parametrize("name", ["PSM1", "ECM"])
def test_compliance_grows_with_load_and_turns_with_gravity(cart: PatientCart, name: str) -> None:
    arm = robot(cart, "only:compliance", 8).arm(name)
    g = arm.gravity_base_default
    q = np.array([0.2, -0.3, 0.15, 0.4, 0.3, -0.2]) if arm.kind == "PSM" else np.array([0.2, -0.3, 0.12, 0.4])
    nominal = arm.nominal.fk(q)[:3, 3]
    p = {load: arm.true_pose(q, g, load)[:3, 3] for load in (0.0, 0.25, 0.5)}
    d = {load: np.linalg.norm(v - nominal) for load, v in p.items()}
    assert 1e-6 < d[0.0] < d[0.25] < d[0.5] < 0.02
    assert (p[0.5] - p[0.0]) @ g > 0.0  # the extra load sags along gravity
    turned = arm.true_pose(q, np.array([1.0, 0.0, 0.0]), 0.25)[:3, 3]
    assert np.linalg.norm(turned - p[0.25]) > 1e-5
    np.testing.assert_allclose(arm.true_pose(q, np.zeros(3), 0.0), arm.nominal.fk(q), atol=1e-12)
    # the same insertion, another orientation against gravity: another deflection
    q_b = q.copy()
    q_b[:2] = [-0.4, 0.35]
    d_b = np.linalg.norm(arm.true_pose(q_b, g, 0.25)[:3, 3] - arm.nominal.fk(q_b)[:3, 3])
    assert abs(d_b - d[0.25]) > 1e-6


def _pivot_offset(arm: ph.ArmPhysics, yaw: float, pitch: float, g: np.ndarray, load: float) -> float:
    """Distance (m) from the nominal RCM to the true shaft line (wrist straight)."""
    q = np.zeros((2, arm.nominal.n_joints))
    q[:, 0], q[:, 1], q[:, 2] = yaw, pitch, [0.08, 0.18]
    p1, p2 = arm.true_pose(q, g, load)[:, :3, 3]
    axis = (p2 - p1) / np.linalg.norm(p2 - p1)
    return float(np.linalg.norm(np.cross(p1, axis)))


def test_the_remote_centre_is_neither_where_configured_nor_fixed(cart: PatientCart) -> None:
    rcm_only = robot(cart, "only:rcm", 1).psm["PSM1"]
    g = rcm_only.gravity_base_default
    offsets = [_pivot_offset(rcm_only, 0.1, pitch, g, 0.0) for pitch in (-0.6, 0.0, 0.6)]
    assert max(offsets) < 2e-3 and np.ptp(offsets) > 2e-5  # moves with the pitch angle
    soft = robot(cart, "only:compliance", 1).psm["PSM1"]
    assert abs(_pivot_offset(soft, 0.1, 0.2, g, 0.5) - _pivot_offset(soft, 0.1, 0.2, g, 0.0)) > 1e-5


def test_instrument_swap_changes_tool_errors_and_nothing_else(cart: PatientCart) -> None:
    rob = robot(cart, seed=9)
    swapped = rob.with_instrument("PSM1", 7)
    t, q = trajectory("PSM")
    arm, new = rob.psm["PSM1"], swapped.psm["PSM1"]
    g = arm.gravity_base_default
    assert np.abs(new.true_pose(q, g) - arm.true_pose(q, g)).max() > 1e-6
    assert np.abs(new.reported_joints(t, q, g) - arm.reported_joints(t, q, g)).max() > 1e-6
    for name in ("PSM3", "ECM"):  # other arms untouched
        _, qq = trajectory(rob.arm(name).kind)
        assert np.array_equal(swapped.arm(name).true_pose(qq, g), rob.arm(name).true_pose(qq, g))
    for source in ARM_SIDE_SOURCES:  # the arm's own errors are kept
        np.testing.assert_equal(new.params.by_source[source], arm.params.by_source[source])
        before = robot(cart, f"only:{source}", 9).psm["PSM1"]
        after = robot(cart, f"only:{source}", 9).with_instrument("PSM1", 7).psm["PSM1"]
        assert np.array_equal(after.true_pose(q, g, 0.2), before.true_pose(q, g, 0.2))
        assert np.array_equal(after.reported_joints(t, q, g, 0.2), before.reported_joints(t, q, g, 0.2))
    for source in ("instrument", "wrist_coupling"):
        for key, value in arm.params.by_source[source].items():
            assert not np.array_equal(new.params.by_source[source][key], value), (source, key)
    # the instrument that came with PSMk is number k; moving it moves its errors
    back = swapped.with_instrument("PSM1", 1).psm["PSM1"]
    assert np.array_equal(back.true_pose(q, g), arm.true_pose(q, g))
    moved = rob.with_instrument("PSM1", 3).psm["PSM1"]
    np.testing.assert_equal(moved.params.by_source["instrument"], rob.psm["PSM3"].params.by_source["instrument"])
    with pytest.raises(PhysicsError, match="no PSM"):
        rob.with_instrument("PSM2", 1)


def test_setup_joint_errors_per_session(cart: PatientCart) -> None:
    m = Magnitudes()
    a0 = draw_setup_joint_errors(m, 0, "A", 0, cart)
    assert {k: v.shape for k, v in a0.items()} == {k: (cart.suj[k].n_active,) for k in cart.suj.arms}
    assert not np.array_equal(a0["PSM1"], draw_setup_joint_errors(m, 0, "A", 1, cart)["PSM1"])
    assert not np.array_equal(a0["PSM1"], draw_setup_joint_errors(m, 0, "B", 0, cart)["PSM1"])
    # size at the arm's base: several millimetres and a fraction of a degree to a degree
    pos, ang = [], []
    for robot_seed in range(15):
        for session in range(10):
            off = draw_setup_joint_errors(m, robot_seed, "A", session, cart)
            for name in ("ECM", "PSM1", "PSM3"):
                suj = cart.suj[name]
                true_T = suj.fk(suj.simulated_position)
                rep_T = suj.fk(suj.simulated_position + off[name])
                pos.append(np.linalg.norm(rep_T[:3, 3] - true_T[:3, 3]))
                cos = (np.trace(rep_T[:3, :3].T @ true_T[:3, :3]) - 1.0) / 2.0
                ang.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    rms_mm, rms_deg = 1e3 * np.sqrt(np.mean(np.square(pos))), np.sqrt(np.mean(np.square(ang)))
    assert 3.0 < rms_mm < 15.0
    assert 0.2 < rms_deg < 1.5


def test_bad_inputs_are_rejected(cart: PatientCart) -> None:
    arm = robot(cart).psm["PSM1"]
    t, q = trajectory("PSM", seconds=1.0)
    g = arm.gravity_base_default
    assert arm.true_pose(q[0], g).shape == (4, 4)
    assert arm.true_pose(q, g).shape == (q.shape[0], 4, 4)
    assert arm.true_pose(q, np.tile(g, (q.shape[0], 1))).shape == (q.shape[0], 4, 4)
    with pytest.raises(PhysicsError, match="expected joint values"):
        arm.true_pose(q[:, :4], g)
    with pytest.raises(PhysicsError, match="unit vector"):
        arm.true_pose(q, 9.81 * g)
    with pytest.raises(PhysicsError, match="load_kg"):
        arm.true_pose(q, g, -1.0)
    with pytest.raises(PhysicsError, match="strictly increasing"):
        arm.reported_joints(t[::-1], q, g)
    with pytest.raises(PhysicsError, match="jaw must have shape"):
        arm.reported_joints(t, q, g, jaw=np.zeros(3))


# --- realism: the tracker protocol of dvrk-errors.md ----------------------------------------------


@pytest.fixture(scope="module")
def psm_poses(cart: PatientCart) -> np.ndarray:
    return tracker_protocol_poses(robot(cart, "none").psm["PSM1"], np.random.default_rng(0), 500)


def test_tracker_protocol_of_a_perfect_arm_leaves_only_tracker_noise(cart: PatientCart, psm_poses) -> None:
    arm = robot(cart, "none").psm["PSM1"]
    exact = tracker_protocol_residual(arm, np.random.default_rng(1), poses=psm_poses[:100], tracker_noise_m=0.0)
    assert exact["mean_mm"] < 1e-6 and exact["raw_max_mm"] < 1e-9
    noisy = tracker_protocol_residual(arm, np.random.default_rng(1), poses=psm_poses[:100])
    assert 0.15 < noisy["mean_mm"] < 0.35  # 0.15 mm per axis: mean of the 3D norm ~0.24 mm


@pytest.mark.slow
def test_psm_matches_the_tracked_real_psm(cart: PatientCart, psm_poses) -> None:
    """Real Classic PSM: 2.18 mm mean (median 2.12, p95 3.87, max 4.97) after the rigid fit."""
    results = [
        tracker_protocol_residual(robot(cart, seed=s).psm["PSM1"], np.random.default_rng(100 + s), poses=psm_poses)
        for s in range(10)
    ]
    means = np.array([r["mean_mm"] for r in results])
    assert np.sum((means >= 1.5) & (means <= 3.0)) >= 8, means
    assert 1.7 < means.mean() < 2.7 and 0.1 < means.std() < 1.0  # a population, not one robot
    for r in results:
        assert r["raw_mean_mm"] > r["mean_mm"]  # the rigid fit removes the rigid part
        assert r["median_mm"] < r["p95_mm"] < r["max_mm"] < 5.0 * r["mean_mm"]


@pytest.mark.slow
def test_ecm_residual_is_plausible(cart: PatientCart) -> None:
    poses = tracker_protocol_poses(robot(cart, "none").ecm, np.random.default_rng(0), 300)
    results = [
        tracker_protocol_residual(robot(cart, seed=s).ecm, np.random.default_rng(s), poses=poses) for s in range(10)
    ]
    means = np.array([r["mean_mm"] for r in results])
    assert np.all((means > 0.3) & (means < 5.0)), means
    assert all(r["raw_mean_mm"] > r["mean_mm"] for r in results)
