"""RCM-consistent ghosts: the IK that keeps the position and gives way in orientation, and the
ghost held by another arm whose shaft passes through that arm's RCM."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dvstear.geometry.interpolation import PoseSeries
from dvstear.kinematics.ik import psm_ik_closest
from dvstear.kinematics.tools import instrument_geometry, psm_for_tool
from dvstear.playback.rcm import RcmGhostTrajectory, shaft_rcm_distance_m
from dvstear.playback.trajectory import GhostTrajectory, PsmTrack

TOOL = "LARGE_NEEDLE_DRIVER:420006[1]"


@pytest.fixture(scope="module")
def kin():
    return psm_for_tool(TOOL)


def test_closest_is_exact_where_the_pose_is_reachable(kin):
    q = np.array([0.2, -0.3, 0.12, 0.5, 0.4, -0.3])
    got, pos, ang = psm_ik_closest(kin, kin.fk(q), q + 0.02)
    assert pos == 0.0 and ang == 0.0
    np.testing.assert_allclose(kin.fk(got), kin.fk(q), atol=1e-9)


@pytest.mark.parametrize("tilt", [0.6, 0.9])
def test_closest_keeps_the_position_and_gives_way_in_orientation(kin, tilt):
    """A tool orientation beyond the wrist's limits: the position is held to 0.01 mm and no joint
    vector inside the limits found by a local random search at the same position does better."""
    q = np.array([0.2, -0.3, 0.12, 0.5, 1.3, -0.3])
    target = kin.fk(q)
    target[:3, :3] = Rotation.from_rotvec([0.0, tilt, 0.0]).as_matrix() @ target[:3, :3]
    got, pos, ang = psm_ik_closest(kin, target, q)
    assert kin.chain.within_limits(got)
    assert pos < 1e-5 and ang > np.radians(5.0)  # out of reach: it says by how much
    rng = np.random.default_rng(0)
    best = np.inf
    for _ in range(4000):
        trial = np.clip(got + rng.normal(0.0, 0.05, 6) * [0.3, 0.3, 0.03, 3, 3, 3], kin.chain.lower, kin.chain.upper)
        f = kin.fk(trial)
        if np.linalg.norm(f[:3, 3] - target[:3, 3]) < 2e-4:
            best = min(best, Rotation.from_matrix(f[:3, :3].T @ target[:3, :3]).magnitude())
    assert ang <= best + np.radians(0.5), (np.degrees(ang), np.degrees(best))


def _trajectory(kin, qs, stamps, poses=None):
    """A recorded PSM1 with its tool at ``fk(q)`` (the expert's RCM at the task origin) or ``poses``."""
    poses = np.stack([kin.fk(q) for q in qs]) if poses is None else poses
    geo = instrument_geometry(kin)
    st = np.asarray(stamps, dtype=np.int64)
    track = PsmTrack("PSM1", PoseSeries(st, poses), st, np.asarray(qs)[:, 4:6], st, np.full(len(st), 0.3), geo, [])
    return GhostTrajectory({"PSM1": track}, [("start", int(st[0]))])


def test_rcm_ghost_shaft_passes_through_the_novices_rcm(kin):
    """The expert's RCM at the origin, the novice's 3 cm away and turned: the ghost's jaws stay on
    the expert's (reachable here), its shaft passes through the novice's RCM, the expert's does not."""
    n = 20
    qs = np.array([[0.1 * np.sin(k / 4), -0.1 + 0.01 * k, 0.12 + 0.002 * k, 0.3, 0.2, -0.1] for k in range(n)])
    stamps = np.arange(n) * 50_000_000
    base = _trajectory(kin, qs, stamps)
    s_T_rcm = np.eye(4)
    s_T_rcm[:3, :3] = Rotation.from_rotvec([0.05, -0.08, 0.1]).as_matrix()
    s_T_rcm[:3, 3] = [0.03, -0.01, 0.005]
    ghost = RcmGhostTrajectory(base, {"PSM1": s_T_rcm}, {"PSM1": kin})
    for t in stamps[::3]:
        t = int(t)
        expert_tool = base.s_T_psm("PSM1", t)
        pose = ghost.s_T_psm("PSM1", t)
        np.testing.assert_allclose(pose[:3, 3], expert_tool[:3, 3], atol=1e-8)
        assert Rotation.from_matrix(pose[:3, :3].T @ expert_tool[:3, :3]).magnitude() < 1e-7
        assert shaft_rcm_distance_m(ghost.parts_s("PSM1", t)[0], s_T_rcm[:3, 3]) < 1e-9
        assert shaft_rcm_distance_m(base.parts_s("PSM1", t)[0], s_T_rcm[:3, 3]) > 5e-3
        assert not ghost.warning("PSM1", t) and ghost.reach("PSM1", t).angle_deg == 0.0


def test_rcm_ghost_warns_where_the_novice_cannot_hold_the_pose(kin):
    """The expert's tool turned 126 degrees about its own x from a pose of the novice's arm with the
    wrist at 75 of its 80 degrees: past what roll and wrist can make up (14 degrees short); the jaws
    keep the position, the orientation gives way and the ghost is flagged."""
    s_T_rcm = np.eye(4)
    s_T_rcm[:3, 3] = [0.02, 0.01, 0.0]
    q_novice = np.array([0.1, 0.05, 0.14, 0.2, 1.3, 0.0])
    target = s_T_rcm @ kin.fk(q_novice)
    target[:3, :3] = target[:3, :3] @ Rotation.from_rotvec([2.2, 0.0, 0.0]).as_matrix()
    qs = np.tile(q_novice, (3, 1))
    base = _trajectory(kin, qs, [0, 50_000_000, 100_000_000], poses=np.stack([target] * 3))
    ghost = RcmGhostTrajectory(base, {"PSM1": s_T_rcm}, {"PSM1": kin})
    reach = ghost.reach("PSM1", 50_000_000)
    assert reach.position_mm < 0.01 and reach.angle_deg > 10.0 and ghost.warning("PSM1", 50_000_000)
    assert shaft_rcm_distance_m(ghost.parts_s("PSM1", 50_000_000)[0], s_T_rcm[:3, 3]) < 1e-9
