"""Transform invariants over seeded random draws; tolerances 1e-9 (algebra on unit-scale numbers)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dvstear.errors import GeometryError
from dvstear.geometry import (
    check_transform,
    compose,
    invert,
    is_rigid,
    pose_fields_from_transform,
    pq_xyzw_from_transform,
    quat_wxyz_from_xyzw,
    quat_xyzw_from_wxyz,
    rotation_angle,
    rotation_angle_between,
    transform_error,
    transform_from_pose_msg,
    transform_from_pq_wxyz,
    transform_from_pq_xyzw,
    transform_points,
)
from tests.conftest import random_transform

TOL = 1e-9
N_DRAWS = 500


def test_inverse_and_chain_cancellation(rng):
    for _ in range(N_DRAWS):
        a_T_b, b_T_c = random_transform(rng), random_transform(rng)
        np.testing.assert_allclose(a_T_b @ invert(a_T_b), np.eye(4), atol=TOL)
        np.testing.assert_allclose(invert(invert(a_T_b)), a_T_b, atol=TOL)
        a_T_c = compose(a_T_b, b_T_c)
        # inner letters cancel: inv(a_T_b) @ a_T_c == b_T_c
        np.testing.assert_allclose(invert(a_T_b) @ a_T_c, b_T_c, atol=TOL)
        np.testing.assert_allclose(invert(a_T_c), invert(b_T_c) @ invert(a_T_b), atol=TOL)


def test_batched_inverse_matches_single(rng):
    stack = np.stack([random_transform(rng) for _ in range(20)])
    inv = invert(stack)
    for single, inv_single in zip(stack, inv, strict=True):
        np.testing.assert_allclose(inv_single, np.linalg.inv(single), atol=TOL)


def test_transform_points_maps_b_into_a(rng):
    a_T_b = random_transform(rng)
    p_b = rng.normal(size=(10, 3))
    p_a = transform_points(a_T_b, p_b)
    np.testing.assert_allclose(transform_points(invert(a_T_b), p_a), p_b, atol=TOL)
    homog = (a_T_b @ np.c_[p_b, np.ones(10)].T).T[:, :3]
    np.testing.assert_allclose(p_a, homog, atol=TOL)


def test_quaternion_round_trips_both_orders(rng):
    for _ in range(N_DRAWS):
        a_T_b = random_transform(rng)
        t, q_xyzw = pq_xyzw_from_transform(a_T_b)
        assert q_xyzw[3] >= 0.0
        np.testing.assert_allclose(transform_from_pq_xyzw(t, q_xyzw), a_T_b, atol=TOL)
        q_wxyz = quat_wxyz_from_xyzw(q_xyzw)
        np.testing.assert_allclose(transform_from_pq_wxyz(t, q_wxyz), a_T_b, atol=TOL)
        np.testing.assert_allclose(quat_xyzw_from_wxyz(q_wxyz), q_xyzw, atol=0)
        # q and -q are the same rotation
        np.testing.assert_allclose(transform_from_pq_xyzw(t, -q_xyzw), a_T_b, atol=TOL)


def test_quaternion_order_is_not_confused():
    # 90 degrees about z: xyzw (0, 0, s, s), wxyz (s, 0, 0, s)
    s = np.sqrt(0.5)
    from_xyzw = transform_from_pq_xyzw([0, 0, 0], [0, 0, s, s])
    from_wxyz = transform_from_pq_wxyz([0, 0, 0], [s, 0, 0, s])
    expected = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float)
    np.testing.assert_allclose(from_xyzw[:3, :3], expected, atol=TOL)
    np.testing.assert_allclose(from_wxyz[:3, :3], expected, atol=TOL)


def test_ros_pose_fields_round_trip(rng):
    class Vec:
        def __init__(self, **kw):
            self.__dict__.update(kw)

    for _ in range(50):
        a_T_b = random_transform(rng)
        fields = pose_fields_from_transform(a_T_b)
        np.testing.assert_allclose(transform_from_pose_msg(fields), a_T_b, atol=TOL)
        msg = Vec(pose=Vec(position=Vec(**fields["position"]), orientation=Vec(**fields["orientation"])))
        np.testing.assert_allclose(transform_from_pose_msg(msg), a_T_b, atol=TOL)
        tf = {"transform": {"translation": fields["position"], "rotation": fields["orientation"]}}
        np.testing.assert_allclose(transform_from_pose_msg(tf), a_T_b, atol=TOL)


def test_pose_msg_errors():
    with pytest.raises(GeometryError, match="not a pose message"):
        transform_from_pose_msg({"position": {"x": 0, "y": 0}})
    with pytest.raises(GeometryError, match="zero norm"):
        transform_from_pose_msg({"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 0}})
    with pytest.raises(GeometryError, match="NaN"):
        transform_from_pq_xyzw([0, 0, 0], [0, 0, np.nan, 1])


def test_check_transform_rejects_bad_input(rng):
    good = random_transform(rng)
    assert is_rigid(good)
    np.testing.assert_array_equal(check_transform(good), good)
    with pytest.raises(GeometryError, match="shape"):
        check_transform(np.eye(3))
    bad = good.copy()
    bad[0, 0] = np.nan
    with pytest.raises(GeometryError, match="NaN"):
        check_transform(bad, name="ecm_T_psm")
    bad = good.copy()
    bad[:3, :3] *= 1.01
    with pytest.raises(GeometryError, match="not rigid"):
        check_transform(bad)
    bad = good.copy()
    bad[:3, 0] *= -1.0
    with pytest.raises(GeometryError, match="reflection"):
        check_transform(bad)
    bad = good.copy()
    bad[3, 0] = 0.5
    with pytest.raises(GeometryError, match="homogeneous"):
        check_transform(bad)
    # tolerance is stated: 1e-6 by default, adjustable
    nearly = good.copy()
    nearly[:3, :3] += 1e-8
    check_transform(nearly)
    nearly[:3, :3] += 1e-5
    assert not is_rigid(nearly)
    check_transform(nearly, tol=1e-3)
    assert list(is_rigid(np.stack([good, bad]))) == [True, False]


def test_rotation_angle_between(rng):
    for _ in range(N_DRAWS):
        a_T_b = random_transform(rng)
        angle = rng.uniform(0.0, np.pi)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        delta = np.eye(4)
        delta[:3, :3] = Rotation.from_rotvec(angle * axis).as_matrix()
        assert abs(rotation_angle_between(a_T_b, a_T_b @ delta) - angle) < 1e-8
        assert abs(rotation_angle(delta) - angle) < 1e-8
    # small angles keep full precision (arccos would lose them)
    tiny = Rotation.from_rotvec([1e-9, 0, 0]).as_matrix()
    assert abs(rotation_angle_between(np.eye(3), tiny) - 1e-9) < 1e-15


def test_transform_error(rng):
    a_T_b = random_transform(rng)
    moved = a_T_b.copy()
    moved[:3, 3] += [0.003, 0.004, 0.0]
    dist, ang = transform_error(a_T_b, moved)
    assert abs(dist - 0.005) < TOL and abs(ang) < TOL
