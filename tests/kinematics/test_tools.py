"""Instrument geometry: the ghost parts walked backwards agree with the arm's own DH frames."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.errors import KinematicsError
from dvstear.geometry import transform_error
from dvstear.kinematics import instrument_geometry, load_psm
from dvstear.kinematics.tools import TOOL_DIMENSIONS


@pytest.mark.parametrize("arm", ["psm-si", "psm-classic"])
def test_parts_match_forward_kinematics(arm, rng):
    psm = load_psm(arm)
    geo = instrument_geometry(psm)
    assert geo.pitch_to_yaw_m == pytest.approx(0.0091)
    assert geo.dimensions.jaw_length_m == pytest.approx(0.0102)
    np.testing.assert_array_equal(geo.psm_T_w, np.eye(4))  # LND: measured_cp is on the yaw axis
    for _ in range(200):
        q = rng.uniform(psm.chain.lower, psm.chain.upper)
        frames = psm.chain.frames(q)
        parts = geo.part_poses(psm.fk(q), q[4], q[5], jaw=0.0)
        for part, index in (("shaft", 3), ("body", 4)):
            dist, ang = transform_error(parts[part], frames[index])
            assert dist < 1e-12 and ang < 1e-9
        # closed jaws sit on the tool frame; the yaw axis is the last DH z axis
        np.testing.assert_allclose(parts["jaw_left"], psm.fk(q), atol=1e-12)
        yaw_axis_rcm = psm.fk(q)[:3, :3] @ geo.yaw_axis_psm
        np.testing.assert_allclose(yaw_axis_rcm, frames[5][:3, 2], atol=1e-12)
        # the pitch axis is 9.1 mm behind the yaw axis
        np.testing.assert_allclose(np.linalg.norm(frames[5][:3, 3] - frames[4][:3, 3]), 0.0091, atol=1e-12)


def test_jaws_open_symmetrically():
    psm = load_psm("psm-si")
    geo = instrument_geometry(psm)
    q = np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    jaw = 0.8
    parts = geo.part_poses(psm.fk(q), 0.0, 0.0, jaw)
    tip_l = (parts["jaw_left"] @ np.r_[geo.jaw_tip_w, 1.0])[:3]
    tip_r = (parts["jaw_right"] @ np.r_[geo.jaw_tip_w, 1.0])[:3]
    # tips are jaw_length * 2 sin(jaw/2) apart, symmetric about the tool axis
    assert np.linalg.norm(tip_l - tip_r) == pytest.approx(2 * 0.0102 * np.sin(jaw / 2), abs=1e-12)
    pivot = psm.fk(q)[:3, 3]
    axis = psm.fk(q)[:3, 2]
    assert (tip_l - pivot) @ axis == pytest.approx((tip_r - pivot) @ axis, abs=1e-12)


def test_unknown_tool_dimensions():
    psm = load_psm("psm-si")
    saved = TOOL_DIMENSIONS.pop("LARGE_NEEDLE_DRIVER:420006")
    try:
        with pytest.raises(KinematicsError, match="no instrument dimensions"):
            instrument_geometry(psm)
    finally:
        TOOL_DIMENSIONS["LARGE_NEEDLE_DRIVER:420006"] = saved
