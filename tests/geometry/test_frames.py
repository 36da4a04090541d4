"""Frame graph: chains with inversion, unknown frames, consistency of redundant paths."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.errors import FrameGraphError
from dvstear.geometry import FrameGraph, invert
from tests.conftest import random_transform


def test_chain_with_inversion(rng):
    cart_T_ecm, ecm_T_lc, lc_T_s = (random_transform(rng) for _ in range(3))
    g = FrameGraph()
    g.add("cart", "ecm", cart_T_ecm)
    g.add("ecm", "lc", ecm_T_lc)
    g.add("lc", "s", lc_T_s)
    np.testing.assert_allclose(g.get("cart", "s"), cart_T_ecm @ ecm_T_lc @ lc_T_s, atol=1e-9)
    np.testing.assert_allclose(g.get("s", "cart"), invert(cart_T_ecm @ ecm_T_lc @ lc_T_s), atol=1e-9)
    np.testing.assert_allclose(g.get("ecm", "ecm"), np.eye(4))
    assert g.chain("s", "cart") == ["s", "lc", "ecm", "cart"]
    assert g.check_consistency() == []


def test_consistency_detects_a_reversed_edge(rng):
    a_T_b, b_T_c = random_transform(rng), random_transform(rng)
    g = FrameGraph()
    g.add("a", "b", a_T_b)
    g.add("b", "c", b_T_c)
    g.add("a", "c", a_T_b @ b_T_c)
    assert g.check_consistency(1e-9, 1e-9) == []
    g.add("a", "c", invert(a_T_b @ b_T_c))  # stored in the wrong direction
    problems = g.check_consistency(1e-6, 1e-6)
    assert problems and {(p.parent, p.child) for p in problems} >= {("a", "c")}


def test_errors(rng):
    g = FrameGraph()
    g.add("a", "b", random_transform(rng))
    g.add("c", "d", random_transform(rng))
    with pytest.raises(FrameGraphError, match="unknown frame 'x'"):
        g.get("a", "x")
    with pytest.raises(FrameGraphError, match="no chain"):
        g.get("a", "d")
    with pytest.raises(FrameGraphError, match="two different frames"):
        g.add("a", "a", np.eye(4))
