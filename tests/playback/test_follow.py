"""Live follow scoring: the lag taken out, the distance left, on a ghost whose path is known."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.chain import TaskCalibration
from dvstear.geometry.interpolation import PoseSeries
from dvstear.kinematics.tools import instrument_geometry, psm_for_tool
from dvstear.playback.follow import FollowScorer, draw_cues
from dvstear.playback.trajectory import GhostTrajectory, PsmTrack

RATE_NS = 10_000_000  # 100 Hz


def _circle(t_s):
    """A tool on a 30 mm circle at 0.15 Hz, and rising slowly."""
    T = np.tile(np.eye(4), (t_s.size, 1, 1))
    a = 2 * np.pi * 0.15 * t_s
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = 0.03 * np.cos(a), 0.03 * np.sin(a), 0.002 * t_s
    return T


@pytest.fixture
def ghost():
    st = np.arange(0, 30_000_000_000, RATE_NS, dtype=np.int64)
    geo = instrument_geometry(psm_for_tool("LARGE_NEEDLE_DRIVER:420006[1]"))
    n = st.size
    track = PsmTrack("PSM1", PoseSeries(st, _circle(st * 1e-9)), st, np.zeros((n, 2)), st, np.zeros(n), geo, [])
    return GhostTrajectory({"PSM1": track}, [("start", 0)])


def _identity_calibration():
    eye = np.eye(4)
    return TaskCalibration(eye, eye, eye, eye, eye, {})


@pytest.mark.parametrize(
    ("lag_s", "offset"), [(0.8, (0.0, 0.0, 0.003)), (1.7, (0.002, -0.002, 0.001)), (0.0, (0, 0, 0))]
)
def test_the_scorer_finds_the_lag_and_the_offset(ghost, lag_s, offset):
    """The live tool (identity chain: its measured_cp is its task pose) ``lag_s`` behind the ghost and
    ``offset`` off: the lag found within one step (0.05 s), the distance is the offset's."""
    scorer = FollowScorer(ghost, _identity_calibration(), ("PSM1",))
    rng = np.random.default_rng(0)
    tip = scorer.tip_psm["PSM1"]
    for t in range(3_000_000_000, 28_000_000_000, RATE_NS):
        rec = t  # the ghost's clock: recording time = video time
        pose = ghost.s_T_psm("PSM1", max(0, rec - int(lag_s * 1e9))).copy()
        pose[:3, 3] += np.asarray(offset) + rng.normal(0, 2e-5, 3)
        scorer.add("PSM1", t, rec, np.eye(4), pose, None)
    s = scorer.summary()["PSM1"]
    assert abs(s["lag_s"] - lag_s) <= 0.05 + 1e-9, s
    # the offset of the tool frame moves the jaw tip by the same vector
    assert abs(s["error_mm"]["mean"] - np.linalg.norm(offset) * 1e3) < 0.15, s
    if lag_s > 0:
        assert s["error_at_zero_lag_mm"] > s["error_mm"]["mean"] + 5.0
    cue = scorer.cue("PSM1")
    assert cue is not None and abs(cue.lag_s - lag_s) <= 0.05 + 1e-9
    assert cue.level == ("good" if np.linalg.norm(offset) * 1e3 <= 3.0 else "fair")
    assert np.isfinite(tip).all()


def test_samples_without_a_pose_are_not_scored(ghost):
    scorer = FollowScorer(ghost, _identity_calibration(), ("PSM1",))
    bad = np.full((4, 4), np.nan)
    scorer.add("PSM1", 1_000_000_000, 1_000_000_000, np.eye(4), bad, None)
    scorer.add("PSM1", 1_100_000_000, 1_100_000_000, np.eye(4), None, None)
    scorer.add("PSM3", 1_200_000_000, 1_200_000_000, np.eye(4), np.eye(4), None)  # no such ghost
    assert scorer.samples["PSM1"] == [] and scorer.summary() == {} and scorer.cue("PSM1") is None


def test_the_cue_is_drawn_in_both_eyes(ghost):
    from dvstear.playback.follow import FollowCue

    imgs = (np.zeros((360, 640, 3), np.uint8), np.zeros((360, 640, 3), np.uint8))
    draw_cues(imgs, [FollowCue("PSM1", 2.0, 0.5), FollowCue("PSM3", 12.0, 0.5)])
    for img in imgs:
        top = img[-100:, :320]
        assert (top[..., 1] > 150).sum() > 500  # green box for the close one
        assert ((top[..., 0] > 150) & (top[..., 1] < 80)).sum() > 500  # red box for the far one
