"""Pose and joint interpolation at arbitrary timestamps (integer nanoseconds)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dvstear.errors import GeometryError
from dvstear.geometry import PoseSeries, interpolate_pose, interpolate_vectors, rotation_angle_between
from tests.conftest import random_transform

TOL = 1e-9


def test_slerp_end_points_and_midpoint(rng):
    for _ in range(200):
        a_T_b_0 = random_transform(rng)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0.01, 3.0)
        delta = np.eye(4)
        delta[:3, :3] = Rotation.from_rotvec(angle * axis).as_matrix()
        delta[:3, 3] = rng.normal(size=3) * 0.01
        a_T_b_1 = a_T_b_0 @ delta
        series = PoseSeries(np.array([1_000, 1_001_000]), np.stack([a_T_b_0, a_T_b_1]))
        np.testing.assert_allclose(series.at(1_000), a_T_b_0, atol=TOL)
        np.testing.assert_allclose(series.at(1_001_000), a_T_b_1, atol=TOL)
        mid = series.at(501_000)
        assert abs(rotation_angle_between(a_T_b_0, mid) - angle / 2) < 1e-8
        assert abs(rotation_angle_between(mid, a_T_b_1) - angle / 2) < 1e-8
        np.testing.assert_allclose(mid[:3, 3], 0.5 * (a_T_b_0[:3, 3] + a_T_b_1[:3, 3]), atol=TOL)
        np.testing.assert_allclose(interpolate_pose(a_T_b_0, a_T_b_1, 0.5), mid, atol=1e-8)


def test_series_samples_a_constant_velocity_motion_exactly():
    # rotation about z at 0.5 rad/s and translation at 10 mm/s, sampled at 100 Hz with jitter
    rng = np.random.default_rng(1)
    stamps = np.cumsum(rng.integers(8_000_000, 12_000_000, size=200)).astype(np.int64)

    def pose(t_ns):
        t = t_ns * 1e-9
        out = np.eye(4)
        out[:3, :3] = Rotation.from_rotvec([0, 0, 0.5 * t]).as_matrix()
        out[:3, 3] = [0.01 * t, 0.0, 0.0]
        return out

    series = PoseSeries(stamps, np.stack([pose(s) for s in stamps]))
    queries = rng.integers(stamps[0], stamps[-1], size=500)
    got = series.at(queries)
    for q, g in zip(queries, got, strict=True):
        np.testing.assert_allclose(g, pose(q), atol=1e-9)


def test_shortest_arc_through_sign_flips():
    r0 = Rotation.from_rotvec([0, 0, 3.0])
    r1 = Rotation.from_rotvec([0, 0, -3.0])  # 0.283 rad away across pi
    a = np.eye(4)
    b = np.eye(4)
    a[:3, :3], b[:3, :3] = r0.as_matrix(), r1.as_matrix()
    mid = interpolate_pose(a, b, 0.5)
    assert abs(Rotation.from_matrix(mid[:3, :3]).magnitude() - np.pi) < 1e-9


def test_vectors_and_extrapolation():
    stamps = np.array([0, 10, 20], dtype=np.int64)
    values = np.array([[0.0, 1.0], [1.0, 3.0], [3.0, 3.0]])
    np.testing.assert_allclose(interpolate_vectors(stamps, values, 5), [0.5, 2.0])
    np.testing.assert_allclose(interpolate_vectors(stamps, values, [15, 20]), [[2.0, 3.0], [3.0, 3.0]])
    np.testing.assert_allclose(interpolate_vectors(stamps, values[:, 0], [0, 10]), [0.0, 1.0])
    with pytest.raises(GeometryError, match="outside"):
        interpolate_vectors(stamps, values, 25)
    np.testing.assert_allclose(interpolate_vectors(stamps, values, 25, extrapolate="clamp"), [3.0, 3.0])


def test_series_validation(rng):
    poses = np.stack([random_transform(rng) for _ in range(3)])
    with pytest.raises(GeometryError, match="strictly increasing"):
        PoseSeries(np.array([0, 5, 5]), poses)
    with pytest.raises(GeometryError, match="integer nanoseconds"):
        PoseSeries(np.array([0.0, 1.0, 2.0]), poses)
    bad = poses.copy()
    bad[1, 0, 0] = np.nan
    with pytest.raises(GeometryError, match="NaN"):
        PoseSeries(np.array([0, 1, 2]), bad)
    single = PoseSeries(np.array([7]), poses[:1])
    np.testing.assert_allclose(single.at(7), poses[0])
    np.testing.assert_allclose(single.at(9, extrapolate="clamp"), poses[0])
