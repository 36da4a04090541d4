"""PSM inverse kinematics: FK(IK(pose)) == pose (1e-9 m, 1e-9 rad), IK(FK(q)) == q, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.errors import GeometryError, KinematicsError, UnreachablePoseError
from dvstear.geometry import transform_error
from dvstear.kinematics import load_psm, psm_ik, psm_ik_all
from dvstear.kinematics.dh import DHChain
from dvstear.kinematics.ik import psm_ik_near
from tests.conftest import shared_data

TOL_M = 1e-9
TOL_RAD = 1e-9


def _ik_of_fk(arm: str, n: int, seed: int) -> None:
    psm = load_psm(arm)
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(psm.chain.lower, psm.chain.upper)
        pose = psm.fk(q)
        # the robot solves IK near its current joints; seed near the truth
        q_ik = psm.ik(pose, q_ref=q + rng.normal(0.0, 0.05, 6))
        dist, ang = transform_error(psm.fk(q_ik), pose)
        assert dist < TOL_M and ang < TOL_RAD
        np.testing.assert_allclose(q_ik, q, atol=1e-8)
        assert psm.chain.within_limits(q_ik)


@pytest.mark.parametrize("arm", ["psm-si", "psm-classic"])
def test_ik_of_fk_over_random_joints(arm):
    _ik_of_fk(arm, n=200, seed=42)


@pytest.mark.slow
@pytest.mark.parametrize("arm", ["psm-si", "psm-classic"])
def test_ik_of_fk_over_thousands_of_random_joints(arm):
    _ik_of_fk(arm, n=3000, seed=43)


def test_fk_of_ik_without_seed_on_real_file():
    psm = load_psm(shared_data("dvrk-config", "arm", "PSM_Si_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_420006.json"))
    rng = np.random.default_rng(7)
    for _ in range(500):
        pose = psm.fk(rng.uniform(psm.chain.lower, psm.chain.upper))
        q = psm_ik(psm, pose)
        dist, ang = transform_error(psm.fk(q), pose)
        assert dist < TOL_M and ang < TOL_RAD


def test_all_solutions_are_valid_and_sorted():
    psm = load_psm("psm-si")
    q = np.array([0.3, -0.2, 0.12, -2.5, 0.3, -0.5])  # roll -2.5 rad and 3.78 rad: same pose
    solutions = psm_ik_all(psm, psm.fk(q), q_ref=q)
    assert len(solutions) == 2
    np.testing.assert_allclose(solutions[0], q, atol=1e-8)
    np.testing.assert_allclose(solutions[1][3], q[3] + 2 * np.pi, atol=1e-8)
    # seeded near the other turn, IK returns that one
    q_other = q.copy()
    q_other[3] += 2 * np.pi
    np.testing.assert_allclose(psm_ik(psm, psm.fk(q), q_ref=q_other), q_other, atol=1e-8)
    for s in solutions:
        dist, ang = transform_error(psm.fk(s), psm.fk(q))
        assert dist < TOL_M and ang < TOL_RAD and psm.chain.within_limits(s)


def test_unreachable_poses_raise_clearly():
    psm = load_psm("psm-si")
    q = np.zeros(6)
    q[2] = 0.1
    pose = psm.fk(q)
    far = pose.copy()
    far[:3, 3] *= 5.0  # 0.47 m from the RCM: beyond the 0.29 m insertion
    with pytest.raises(UnreachablePoseError, match=r"insertion = 0\.4\d+ m outside \[0, 0\.29\]"):
        psm.ik(far)
    # a tool orientation the wrist cannot reach (wrist pitch beyond +-80 degrees)
    q_bad = np.array([0.0, 0.0, 0.12, 0.0, 1.55, 0.0])
    with pytest.raises(UnreachablePoseError, match="outside"):
        psm.ik(psm.fk(q_bad))
    with pytest.raises(GeometryError, match="not rigid"):
        psm.ik(np.diag([2.0, 1.0, 1.0, 1.0]))


def test_ik_rejects_other_chains():
    psm = load_psm("psm-si")
    odd = type(psm)(name="X", generation="Si", source="x.json", chain=DHChain(psm.chain.links[:5]), tool=psm.tool)
    with pytest.raises(KinematicsError, match="closed-form IK supports the dVRK PSM"):
        odd.ik(np.eye(4))


def test_ik_along_a_trajectory_is_psm_ik_near_node_after_node():
    """``psm_ik_track`` (anchors in order, the rest polished together) gives the joints that
    ``psm_ik_near`` finds node after node, to 1e-9; from a guess (the same poses a little moved) too;
    a pose out of reach is refused with its index."""
    from dvstear.errors import DvstearError
    from dvstear.kinematics.ik import psm_ik_track

    psm = load_psm("psm-si")
    t = np.linspace(0.0, 20.0, 700)
    q = np.stack(
        [
            0.3 * np.sin(0.3 * t),
            0.2 * np.cos(0.2 * t),
            0.12 + 0.03 * np.sin(0.5 * t),
            0.8 * np.sin(0.4 * t),
            0.5 * np.sin(0.7 * t),
            0.4 * np.cos(0.6 * t),
        ],
        axis=1,
    )
    poses = psm.fk(q)
    seq, prev = [], None
    for T in poses:
        prev = psm_ik(psm, T) if prev is None else psm_ik_near(psm, T, prev)
        seq.append(prev)
    track = psm_ik_track(psm, poses)
    np.testing.assert_allclose(track, np.array(seq), atol=1e-9)
    np.testing.assert_allclose(psm.fk(track), poses, atol=1e-9)
    moved = poses.copy()
    moved[:, :3, 3] += 0.001  # a millimetre: the sag's size
    again = psm_ik_track(psm, moved, q_guess=track)
    np.testing.assert_allclose(psm.fk(again), moved, atol=1e-9)
    far = poses.copy()
    far[350, :3, 3] += 1.0  # a metre off: out of reach
    with pytest.raises(DvstearError) as err:
        psm_ik_track(psm, far)
    assert getattr(err.value, "node", None) == 350
