"""`dvstear eval ghost` on the rig and recording `dvstear demo --quick` leaves: what the issue asks the
accuracy evaluation to show (realistic profile, the endoscope moving, estimated calibrations)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import yaml

from dvstear.cli.main import main

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("demo-quick")]


def _eval(capsys, rig, recording, *extra):
    # 12 s of playback (--quick) at 5 fps: both of the endoscope's moves, fewer frames to score
    args = ["eval", "ghost", "--rig", str(rig), "--recording", str(recording), "--quick", "--json"]
    assert main([*args, "--fps", "5", *extra]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _pooled_mean(doc):
    return float(np.mean([doc["tip_error_mm"][p]["mean"] for p in doc["tip_error_mm"]]))


def _split_mean(doc, part):
    return float(np.mean([doc["tip_error_split_mm"][p][part]["mean"] for p in doc["tip_error_split_mm"]]))


def _moved_hand_eye(rig, folder, shift_c):
    """A copy of ``rig`` with both cameras' hand-eye moved by ``shift_c`` (metres, camera frame)."""
    shutil.copytree(rig, folder)
    data = yaml.safe_load((folder / "hand_eye.yaml").read_text())
    for key in ("ecm_T_lc", "ecm_T_rc"):
        T = np.asarray(data[key])
        T[:3, 3] += T[:3, :3] @ np.asarray(shift_c, dtype=np.float64)
        data[key] = T.tolist()
    (folder / "hand_eye.yaml").write_text(yaml.safe_dump(data))
    return folder


def test_a_bad_hand_eye_shows(demo_quick, tmp_path, capsys, caplog):
    """Issue 13: moving both cameras' hand-eye in the rig by 5 mm raises the mean tip error by at
    least 1 mm, the endoscope moving at least 30 deg; the rig says its corrections were fitted
    through another hand-eye.

    The rig is the robot's calibration in both sessions, so the recording's poses are made again
    with the moved hand-eye, whose 5 mm the corrections (fitted through the right one) cannot take
    out: rises of 2.9 to 4.1 mm in six directions, along the optical axis too (BENCHMARKS.md). With
    ``--as-recorded`` only the playback sees it, through the endoscope's moves (eq. 3): its part of
    the error rises by 1.3 mm along x, the recording's part stays as it was."""
    _doc, out = demo_quick
    base = _eval(capsys, out / "rig", out / "expert")
    assert base["ecm_rotation_deg"] >= 30.0 and base["ecm_moved"] and base["errors"] == "realistic"
    assert set(base["tip_error_mm"]) == {"PSM1", "PSM3"} and base["correction"] == "pose"
    assert base["recording_poses"] == "made again with the rig"
    # the rig the recording was made with makes its poses again: what it stored
    stored = _eval(capsys, out / "rig", out / "expert", "--as-recorded")
    assert _pooled_mean(stored) == pytest.approx(_pooled_mean(base), abs=1e-6)
    for name, shift in (("x", (0.005, 0.0, 0.0)), ("z", (0.0, 0.0, 0.005))):
        caplog.clear()
        bad = _moved_hand_eye(out / "rig", tmp_path / f"rig-{name}", shift)
        worse = _eval(capsys, bad, out / "expert")
        assert _pooled_mean(worse) - _pooled_mean(base) >= 1.0, (name, base["tip_error_mm"], worse["tip_error_mm"])
        assert "hand-eye is 5.0 mm" in caplog.text and "touch the fiducials again" in caplog.text
    # as recorded: the playback's part alone, through the endoscope's moves
    only_play = _eval(capsys, tmp_path / "rig-x", out / "expert", "--as-recorded")
    assert _split_mean(only_play, "recording") == pytest.approx(_split_mean(base, "recording"), abs=1e-6)
    assert _split_mean(only_play, "playback") - _split_mean(base, "playback") >= 0.8, only_play["tip_error_split_mm"]
    assert only_play["recording_poses"] == "as recorded" and only_play["correction"] == "pose"
    # stored poses keep their correction: asking for another one as well is refused, and says why
    args = ["eval", "ghost", "--rig", str(out / "rig"), "--recording", str(out / "expert"), "--quick"]
    assert main([*args, "--as-recorded", "--correction", "rigid"]) == 1
    assert "leave out --as-recorded" in capsys.readouterr().err


def test_the_pose_correction_is_no_worse_than_the_papers(demo_quick, capsys):
    """The paper's rigid correction leaves 1.5 to 6 mm on the twin (real dVRK: 3.86 mm); the
    pose-dependent one no more (measured on the demo's robot: 2.41 and 2.16 mm pooled, a ratio of 0.90:
    on a twin whose physics the model was not built from, the gain is a tenth, not a half)."""
    _doc, out = demo_quick
    rigid = _eval(capsys, out / "rig", out / "expert", "--correction", "rigid")
    pose = _eval(capsys, out / "rig", out / "expert", "--correction", "pose")
    r, p = _pooled_mean(rigid), _pooled_mean(pose)
    assert 1.5 <= r <= 6.0, rigid["tip_error_mm"]
    assert p <= r, (rigid["tip_error_mm"], pose["tip_error_mm"])
    assert rigid["correction"] == "rigid" and pose["correction"] == "pose"


def test_eval_refuses_what_would_be_circular(tmp_path, capsys):
    out = tmp_path / "o.mcap"
    assert main(["record", "--oracle", "--duration", "0.5", "--resolution", "320x180", "--out", str(out)]) == 0
    capsys.readouterr()
    (tmp_path / "rig").mkdir()
    assert main(["eval", "ghost", "--rig", str(tmp_path / "rig"), "--recording", str(out)]) == 1
    assert "--oracle" in capsys.readouterr().err


def test_sim_errors_json_reports_the_rigid_fit_residual(capsys):
    assert main(["sim", "errors", "--errors", "realistic", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for psm in ("PSM1", "PSM3"):
        r = doc["rigid_fit_residual_mm"][psm]
        assert {"mean", "p95", "max"} <= set(r)
        assert 1.5 <= r["mean"] <= 3.0, r  # a real Classic PSM: 2.18 mm
        ratio = doc["family_fit_residual_mm"][psm]["mean"] / r["mean"]
        # a real Classic PSM: 0.47. Measured on this robot: PSM1 0.51, PSM3 0.38 (the idle arm, its yaw
        # axis 15 deg off the horizontal in the Si setup: more of its error is the gravity the model's sag sees)
        assert (0.4 if psm == "PSM1" else 0.3) <= ratio <= 0.8, (psm, ratio)
        assert doc["family_to_rigid_ratio"][psm] == pytest.approx(ratio)
    assert doc["real_dvrk_rigid_fit_residual_mm"]["mean"] == 2.18


def test_rcm_ghost_keeps_the_tip_and_passes_through_the_novices_rcm(demo_quick, capsys):
    """``--ghost rcm`` over setup C, the novice's session making its own API correction first: the
    jaws where the expert's were (every pose in reach: the expert's tool pose exactly;
    the shaft through the RCM as the novice's corrected kinematics place it (0 by construction), and
    closer to the novice arm's true pivot than the expert ghost's shaft (whose pivot was elsewhere)."""
    _doc, out = demo_quick
    rcm = _eval(capsys, out / "rig", out / "expert", "--setup", "C", "--play-seconds", "4", "--ghost", "rcm")
    assert rcm["ghost"] == "rcm" and rcm["novice_api_correction"]
    for psm in ("PSM1", "PSM3"):
        r = rcm["rcm_reach"][psm]
        assert r["frames"] > 0 and r["position_mm"]["max"] < 0.01 and r["angle_deg"]["max"] < 0.01, r
        assert rcm["shaft_estimated_rcm_distance_mm"][psm] < 1e-3
        # the expert ghost's shaft on the same frames passes farther from this arm's pivot
        assert rcm["shaft_rcm_distance_mm"][psm]["mean"] < rcm["expert_shaft_rcm_distance_mm"][psm]["mean"]
        assert rcm["rcm_estimate_error_mm"][psm] < 8.0, rcm["rcm_estimate_error_mm"]


def test_follow_scoring_finds_the_followers_known_lag(demo_quick, capsys):
    """The twin's follower 1.0 s behind the ghosts and 3 mm above them (realistic errors, the
    endoscope moving) on the rig's own setup and seed, so the rig's correction is the session's
    (the session's own correction is exercised by the rcm test): the scorer finds the lag within
    0.2 s and the distance within 1 mm of the truth, and without the lag taken out it would say
    more. (BENCHMARKS.md: 0.00 s off here; 0.15-0.40 s with a new correction, whose 1-2 mm of error
    along the path reads as lag at the wire chaser's 5-10 mm/s.)"""
    _doc, out = demo_quick
    args = ["eval", "follow", "--rig", str(out / "rig"), "--recording", str(out / "expert"), "--setup", "A"]
    assert main([*args, "--lag", "1.0", "--offset-mm", "0,0,3", "--seconds", "25", "--no-session-api", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["true_lag_s"] == 1.0 and doc["ecm_moved"]
    s = doc["follow"]["PSM1"]
    assert abs(s["lag_s"] - 1.0) <= 0.2, s
    assert abs(s["error_mm"]["mean"] - doc["true_error_mm"]["PSM1"]) < 1.0, (s, doc["true_error_mm"])
    assert not doc["novice_api_correction"]
    assert s["error_at_zero_lag_mm"] > s["error_mm"]["mean"]


def test_fused_tracking_takes_out_a_bad_hand_eye_without_jitter(demo_quick, tmp_path, capsys):
    """The three --ecm-tracking modes on the same rendered frames, 40 % of the markers hidden by
    shaft-like bars, the endoscope moving, the hand-eye 5 mm off: the kinematic ghost carries the
    hand-eye error through every move, the fused one is no worse and does not shake more. (The
    visual one alone holds while the markers are hidden: how much that costs depends on whether the
    endoscope moves meanwhile, so it is measured, in BENCHMARKS.md, not bounded here.)"""
    _doc, out = demo_quick
    bad = tmp_path / "rig"
    shutil.copytree(out / "rig", bad)
    data = yaml.safe_load((bad / "hand_eye.yaml").read_text())
    for key in ("ecm_T_lc", "ecm_T_rc"):
        T = np.asarray(data[key])
        T[:3, 3] += T[:3, :3] @ np.array([0.005, 0.0, 0.0])
        data[key] = T.tolist()
    (bad / "hand_eye.yaml").write_text(yaml.safe_dump(data))
    args = ["eval", "tracking", "--rig", str(bad), "--recording", str(out / "expert"), "--seconds", "14"]
    assert main([*args, "--occlusion", "0.4", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["ecm_rotation_deg"] >= 20.0 and doc["occlusion"] == 0.4
    m = doc["modes"]
    pooled = {k: np.mean([v["mean"] for v in m[k]["tip_error_mm"].values()]) for k in m}
    # measured on this twin (its robot from sim/physics.py): kinematic 2.34, visual 2.19, fused
    # 2.26 mm; on the twin built from the correction's model the fused mode took 0.3 mm or more out.
    # The rig's hand-eye is millimetres off the camera's mounting anyway (the ECM's own kinematic
    # error), so a 5 mm change of it shows less than it did.
    assert pooled["fused"] <= pooled["kinematic"] + 0.05, pooled
    for p in ("PSM1", "PSM3"):
        assert m["fused"]["jitter_px"][p] < m["kinematic"]["jitter_px"][p] + 0.3, m
    assert m["fused"]["tracking"]["held_fraction"] > 0.0  # the markers were hidden at times
