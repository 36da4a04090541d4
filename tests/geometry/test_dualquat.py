"""Dual quaternions: round trips, products matching matrix products, conjugate as inverse."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.errors import GeometryError
from dvstear.geometry import DualQuaternion, invert
from tests.conftest import random_transform

TOL = 1e-9


def test_round_trip_and_unit(rng):
    for _ in range(500):
        a_T_b = random_transform(rng)
        dq = DualQuaternion.from_transform(a_T_b)
        assert dq.is_unit()
        np.testing.assert_allclose(dq.to_transform(), a_T_b, atol=TOL)
        np.testing.assert_allclose(DualQuaternion.from_vector(dq.as_vector()).to_transform(), a_T_b, atol=TOL)
        # -dq is the same motion
        neg = DualQuaternion(-dq.real, -dq.dual)
        np.testing.assert_allclose(neg.to_transform(), a_T_b, atol=TOL)


def test_product_and_conjugate(rng):
    for _ in range(500):
        a_T_b, b_T_c = random_transform(rng), random_transform(rng)
        prod = DualQuaternion.from_transform(a_T_b) * DualQuaternion.from_transform(b_T_c)
        np.testing.assert_allclose(prod.to_transform(), a_T_b @ b_T_c, atol=TOL)
        conj = DualQuaternion.from_transform(a_T_b).conjugate()
        np.testing.assert_allclose(conj.to_transform(), invert(a_T_b), atol=TOL)
        ident = DualQuaternion.from_transform(a_T_b) * conj
        np.testing.assert_allclose(ident.as_vector(), DualQuaternion.identity().as_vector(), atol=TOL)


def test_normalisation(rng):
    a_T_b = random_transform(rng)
    dq = DualQuaternion.from_transform(a_T_b)
    scaled = DualQuaternion(3.0 * dq.real, 3.0 * dq.dual + 0.01 * dq.real)
    assert not scaled.is_unit()
    unit = scaled.normalized()
    assert unit.is_unit()
    np.testing.assert_allclose(unit.to_transform(), a_T_b, atol=1e-9)
    with pytest.raises(GeometryError, match="zero real part"):
        DualQuaternion(np.zeros(4), np.ones(4)).normalized()
    with pytest.raises(GeometryError, match="NaN"):
        DualQuaternion(np.full(4, np.nan), np.zeros(4))
