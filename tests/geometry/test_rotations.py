"""Rotation averaging: sign-flipped quaternions, weights, and noisy samples around a known mean."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dvstear.errors import GeometryError
from dvstear.geometry import (
    align_quaternion_signs,
    average_quaternions_xyzw,
    average_rotations,
    average_transforms,
    rotation_angle_between,
)
from tests.conftest import random_transform


def test_average_of_sign_flipped_quaternions_is_the_rotation(rng):
    for _ in range(200):
        q = Rotation.random(random_state=rng).as_quat()
        signs = rng.choice([-1.0, 1.0], size=9)
        samples = signs[:, None] * q[None, :]
        mean = average_quaternions_xyzw(samples)
        assert abs(abs(mean @ q) - 1.0) < 1e-9
        # a naive component mean of these samples would be wrong; ours is sign-aligned to the first
        assert mean @ samples[0] > 0.0


def test_weighted_average_of_two_rotations_is_between_them():
    r0 = Rotation.from_rotvec([0.0, 0.0, 0.0])
    r1 = Rotation.from_rotvec([0.0, 0.0, 0.4])
    q = np.stack([r0.as_quat(), -r1.as_quat()])  # second sign-flipped on purpose
    mean = average_quaternions_xyzw(q, weights=[1.0, 1.0])
    assert abs(Rotation.from_quat(mean).as_rotvec()[2] - 0.2) < 1e-9
    mean = average_quaternions_xyzw(q, weights=[3.0, 1.0])
    angle = Rotation.from_quat(mean).as_rotvec()[2]
    assert 0.05 < angle < 0.2
    mean = average_quaternions_xyzw(q, weights=[0.0, 1.0])
    assert abs(Rotation.from_quat(mean).as_rotvec()[2] - 0.4) < 1e-9


def test_noisy_average_converges(rng):
    truth = Rotation.random(random_state=rng)
    noise = Rotation.from_rotvec(rng.normal(0.0, 0.02, size=(2000, 3)))
    samples = (truth * noise).as_matrix()
    mean = average_rotations(samples)
    # 2000 samples of 0.02 rad noise per axis: standard error ~ 0.02 / sqrt(2000) = 4.5e-4 rad
    assert rotation_angle_between(mean, truth.as_matrix()) < 2e-3


def test_average_transforms(rng):
    base = random_transform(rng)
    stack = np.stack([base.copy() for _ in range(5)])
    stack[:, :3, 3] += np.linspace(-0.01, 0.01, 5)[:, None]
    mean = average_transforms(stack)
    np.testing.assert_allclose(mean, base, atol=1e-9)


def test_align_and_errors(rng):
    q = Rotation.random(4, random_state=rng).as_quat()
    q[1:] *= -1
    aligned = align_quaternion_signs(q)
    assert np.all(aligned @ aligned[0] >= 0)
    with pytest.raises(GeometryError, match="weights"):
        average_quaternions_xyzw(q, weights=[1, 1, 1])
    with pytest.raises(GeometryError, match="non-negative"):
        average_quaternions_xyzw(q, weights=[1, -1, 1, 1])
    with pytest.raises(GeometryError, match="NaN"):
        average_quaternions_xyzw(np.full((2, 4), np.nan))
