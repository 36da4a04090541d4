"""The task tracker's filter: measurements gated, smoothed on SE(3), held when the markers are hidden."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dvstear.chain import TaskCalibration
from dvstear.registration.tracking import TaskTracker, TrackingConfig, blend_pose
from dvstear.tasks.definition import load_task


def _pose(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_blend_takes_the_short_way_and_keeps_a_rotation():
    a = _pose([0, 0, 3.0], [0, 0, 0.1])
    b = _pose([0, 0, -3.0], [0.01, 0, 0.1])  # 0.28 rad away the short way, not 6 rad
    m = blend_pose(a, b, 0.5)
    assert np.degrees(Rotation.from_matrix(a[:3, :3].T @ m[:3, :3]).magnitude()) < 9.0
    np.testing.assert_allclose(m[:3, 3], [0.005, 0, 0.1])
    np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-12)


class _Scripted(TaskTracker):
    """The tracker with its per-frame measurements given (None: too few markers)."""

    script: list

    def measure(self, left, right):
        return self.script.pop(0)


def _tracker(mode, script, **cfg):
    eye = np.eye(4)
    lci = _pose([0.1, 0, 0], [0, 0, 0.12])
    cal = TaskCalibration(lci, lci, eye, eye, eye, {})
    t = _Scripted(cal, (None, None), load_task("wire-chaser"), mode, TrackingConfig(**cfg) if cfg else None)
    t.script = list(script)
    return t, cal


def test_fused_takes_out_a_constant_error_and_holds_it_when_the_markers_are_hidden():
    """The markers say the task sits 4 mm off where the registration put it: the fused pose moves
    there (filtered), and keeps that correction while the markers are hidden and the ECM moves."""
    truth_offset = _pose([0, 0, 0], [0.004, 0, 0])
    ecm_poses = [_pose([0, 0.002 * k, 0], [0.001 * k, 0, 0]) for k in range(60)]
    _, cal = _tracker("fused", [])
    script = [cal.lc_T_s(T) @ truth_offset for T in ecm_poses[:40]] + [None] * 20
    tr, _ = _tracker("fused", script)
    for T in ecm_poses:
        lc = tr.update(None, None, T)
    want = cal.lc_T_s(ecm_poses[-1]) @ truth_offset
    assert np.linalg.norm(lc[:3, 3] - want[:3, 3]) < 2e-4
    assert tr.last == "held" and tr.stats.held == 20 and tr.stats.measured == 40


def test_an_outlier_is_rejected_and_a_run_of_agreeing_ones_is_followed():
    base = _pose([0.1, 0, 0], [0, 0, 0.12])
    moved = base @ _pose([0, 0, 0], [0.02, 0, 0])  # 20 mm away: beyond the gate
    tr, _ = _tracker("visual", [base, base, moved, base] + [moved] * 5, gate_mm=6.0, gate_deg=4.0, alpha=0.5)
    eye = np.eye(4)
    for _ in range(3):
        tr.update(None, None, eye)
    assert tr.last == "rejected"
    np.testing.assert_allclose(tr.update(None, None, eye), base, atol=1e-12)  # the outlier left no trace
    for _ in range(5):
        lc = tr.update(None, None, eye)
    np.testing.assert_allclose(lc, moved, atol=1e-12)  # five in a row: the task has moved (re-acquired)
    assert tr.stats.reacquired == 1


def test_kinematic_is_eq3_for_each_eye():
    tr, cal = _tracker("kinematic", [])
    T = _pose([0, 0.3, 0], [0.01, 0.02, 0])
    tr.update(None, None, T)
    lc, rc = tr.views(T)
    np.testing.assert_allclose(lc, cal.lc_T_s(T))
    np.testing.assert_allclose(rc, cal.rc_T_s(T))
