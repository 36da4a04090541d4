"""The twin's kinematics: setups, the documented error model, determinism, scripted performers."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.geometry import rotation_angle_between, transform_error
from dvstear.sim import NOVICE, DVRKTwin, EcmMove, ErrorModel, load_setup
from dvstear.sim.stats import reported_pose_errors


def test_setups_are_clearly_different():
    setups = [load_setup(n) for n in "ABC"]
    for a, b in ((0, 1), (0, 2), (1, 2)):
        sa, sb = setups[a], setups[b]
        dist, ang = transform_error(sa.cart_T_s, sb.cart_T_s)
        assert dist > 0.05 and ang > np.deg2rad(15), "the task sits elsewhere"
        assert np.abs(sa.ecm_joints - sb.ecm_joints).max() > 0.1, "the endoscope points elsewhere"
        for arm in ("ECM", "PSM1", "PSM3"):
            assert np.abs(sa.suj[arm] - sb.suj[arm]).max() > 0.05, f"{arm} setup joints moved"


@pytest.mark.parametrize("setup", ["A", "B", "C"])
def test_rigid_error_profile_statistics(setup, capsys):
    twin = DVRKTwin(task="pick-and-place", setup=setup, error_model=ErrorModel.profile("rigid"))
    for arm in twin.psm_names:
        s = reported_pose_errors(twin, arm, step_s=0.5)
        with capsys.disabled():
            print(
                f"\nsetup {setup} {arm}: reported-vs-true L2 {s.l2_mm_mean:.1f} +- {s.l2_mm_std:.1f} mm "
                f"({s.l2_mm_min:.1f}..{s.l2_mm_max:.1f}), angle {s.angle_deg_mean:.2f} deg; "
                f"instrument part {s.instrument_mm_mean:.2f} mm (max {s.instrument_mm_max:.2f}), "
                f"{s.instrument_deg_mean:.2f} deg"
            )
        # the rigid profile is the setup joints' per-session error alone (``dvstear.sim.physics``: a
        # few millimetres at each arm's base on an Si cart, up to the Classic's 50 mm cube), fixed for
        # a session; the instrument reports the truth but for the joints' noise
        assert s.l2_mm_min >= 0.5 and s.l2_mm_max <= 50.0
        assert s.l2_mm_std < 0.5
        assert s.instrument_mm_mean < 0.1


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1])  # (seed 0: `sim errors --json` in tests/eval)
def test_realistic_profile_is_as_far_from_rigid_as_a_real_dvrk(seed, capsys):
    """The tracker study's protocol (best rigid fit of both unknown transforms over 507 poses)
    leaves what a real Classic PSM leaves (mean 2.18 mm, ``dvrk-errors.md``), and the project's pose
    model fitted in hindsight about half of it (the real PSM: 0.47). The physics is not tuned to
    this: each robot's mechanics are drawn from their own magnitudes."""
    from dvstear.eval.realism import tracker_study

    twin = DVRKTwin(task="wire-chaser", setup="A", seed=seed)
    assert twin.error_model.name == "realistic"  # the default
    for arm in twin.psm_names:
        st = tracker_study(twin, arm, poses=300, family_poses=120)
        r = st["rigid_fit_residual_mm"]
        with capsys.disabled():
            print(
                f"\nseed {seed} {arm}: rigid-fit residual {r['mean']:.2f} p95 {r['p95']:.2f}, ratio {st['ratio']:.2f}"
            )
        assert 1.2 <= r["mean"] <= 4.0, st  # robot to robot: 1.4-4.0 mm over seeds 0-2
        assert 0.3 <= st["ratio"] <= 0.85, st
    rigid = DVRKTwin(task="wire-chaser", setup="A", seed=seed, error_model=ErrorModel.profile("rigid"))
    assert tracker_study(rigid, "PSM1", poses=100, family_poses=50)["rigid_fit_residual_mm"]["mean"] < 0.3


def test_realistic_video_lags_and_touches_miss():
    twin = DVRKTwin(task="wire-chaser", setup="A", script=("touch", "PSM1", ("m0_c0", "m0_c1", "m0_c2")))
    lags = [twin.epoch_ns + k * 33_000_000 - twin.capture_ns(twin.epoch_ns + k * 33_000_000) for k in range(50)]
    assert min(lags) >= 45_000_000 and max(lags) <= 65_000_000 and len(set(lags)) > 10  # latency with jitter
    misses = [np.linalg.norm(v) for v in twin.run.outcome["touch_offsets_s"].values()]
    assert all(0.0001 <= m <= 0.0015 for m in misses)
    exact = DVRKTwin(task="wire-chaser", setup="A", error_model=ErrorModel.perfect())
    assert exact.capture_ns(exact.epoch_ns + 5) == exact.epoch_ns + 5


def test_perfect_error_model_reports_the_truth():
    twin = DVRKTwin(task="wire-chaser", setup="B", error_model=ErrorModel.perfect())
    truth = twin.evaluation()
    for k in range(0, 4000, 400):
        stamp = twin.epoch_ns + k * 10_000_000
        for arm in twin.psm_names:
            rep = twin.reported_arm(arm, stamp, k)
            dist, ang = transform_error(rep.measured_cp, truth.ecm_T_psm(arm, stamp))
            assert dist < 1e-9 and ang < 1e-9
            q, _jaw = truth.psm_joints(arm, stamp)
            np.testing.assert_allclose(rep.joint_positions, q, atol=1e-12)
        ecm = twin.reported_arm("ECM", stamp, k)
        np.testing.assert_allclose(ecm.measured_cp, truth.cart_T_ecm(stamp), atol=1e-12)


def test_latency_delays_the_report():
    em = ErrorModel.perfect()
    twin = DVRKTwin(task="wire-chaser", setup="A", error_model=ErrorModel(**{**em.__dict__, "latency_ns": 50_000_000}))
    truth = twin.evaluation()
    stamp = twin.epoch_ns + 20_000_000_000
    rep = twin.reported_arm("PSM1", stamp, 0)
    dist, _ = transform_error(rep.measured_cp, truth.ecm_T_psm("PSM1", stamp - 50_000_000))
    assert dist < 1e-9 and rep.stamp_ns == stamp


@pytest.mark.slow
def test_same_seed_same_trajectories():
    a, b, c = (DVRKTwin(task="wire-chaser", setup="C", seed=s) for s in (5, 5, 6))
    for k in (0, 1234, 3333):
        stamp = a.epoch_ns + k * 10_000_000
        ra, rb, rc = (t.reported_arm("PSM1", stamp, k) for t in (a, b, c))
        np.testing.assert_array_equal(ra.measured_cp, rb.measured_cp)
        np.testing.assert_array_equal(ra.joint_positions, rb.joint_positions)
        assert not np.array_equal(ra.measured_cp, rc.measured_cp)
    np.testing.assert_array_equal(a.run.s_T_psm["PSM1"], b.run.s_T_psm["PSM1"])


def test_a_batch_of_ticks_is_the_ticks_one_by_one():
    """The sources read the twin many ticks at a time; each message is the same as read alone,
    whichever batch (and noise block) it falls in."""
    twin = DVRKTwin(task="wire-chaser", setup="B", seed=3)
    samples = np.array([0, 1, 255, 256, 257, 1000, 3001])
    stamps = twin.epoch_ns + samples * 10_000_000
    many = twin.reported_arms(stamps, samples)
    alone = DVRKTwin(task="wire-chaser", setup="B", seed=3)
    for arm in ("ECM", *twin.psm_names):
        for i, (stamp, k) in enumerate(zip(stamps, samples, strict=True)):
            one = alone.reported_arm(arm, int(stamp), int(k))
            np.testing.assert_allclose(many[arm][i].measured_cp, one.measured_cp, rtol=0, atol=1e-12)
            np.testing.assert_allclose(many[arm][i].joint_positions, one.joint_positions, rtol=0, atol=1e-12)
            assert many[arm][i].stamp_ns == one.stamp_ns == stamp and many[arm][i].jaw == one.jaw
    # and the noise differs from sample to sample
    assert not np.allclose(many["PSM1"][0].joint_positions, many["PSM1"][1].joint_positions, atol=0, rtol=0)


def test_expert_wire_chaser():
    twin = DVRKTwin(task="wire-chaser", setup="A")
    run = twin.run
    assert 45.0 <= run.duration_s <= 49.0  # the paper's expert: about 47 s
    assert set(run.segments) >= {"start", "half_way", "end"}
    assert run.segments["start"] < run.segments["half_way"] < run.segments["end"]
    assert len(run.clutch) >= 2
    truth = twin.evaluation()
    stamps = twin.epoch_ns + np.arange(0, twin.duration_ns, 100_000_000)
    gaps = [twin.ring_clearance_m(int(s)) for s in stamps]
    assert min(gaps) > 0.0, "the expert never touches the wire"
    # the ring really goes from the start mark to the end mark along the wire
    wc = twin.task.wire_chaser
    ring_start = truth.object_pose_s("ring", twin.epoch_ns)[:3, 3]
    ring_end = truth.object_pose_s("ring", twin.epoch_ns + int(run.segments["end"] * 1e9))[:3, 3]
    assert np.linalg.norm(ring_start - wc.point_at(wc.marks["start"])) < 0.002
    assert np.linalg.norm(ring_end - wc.point_at(wc.marks["end"])) < 0.002
    # the arm holds still while clutched; the jaw opens to release the ring
    on, off = run.clutch[0]
    p_on = truth.s_T_psm("PSM1", twin.epoch_ns + int((on + 0.05) * 1e9))
    p_off = truth.s_T_psm("PSM1", twin.epoch_ns + int((off - 0.05) * 1e9))
    assert transform_error(p_on, p_off)[0] < 2e-4
    assert run.jaw["PSM1"].max() > 0.5 and abs(run.jaw["PSM1"][-1]) < 0.05
    # PSM3 stays out of the way
    assert np.ptp(run.s_T_psm["PSM3"][:, :3, 3], axis=0).max() < 0.003


@pytest.mark.slow
def test_novice_is_slower_and_touches_the_wire():
    expert = DVRKTwin(task="wire-chaser", setup="A")
    novice = DVRKTwin(task="wire-chaser", setup="A", performer=NOVICE)
    assert novice.run.duration_s > 1.3 * expert.run.duration_s
    stamps = novice.epoch_ns + np.arange(0, novice.duration_ns, 50_000_000)
    contacts = int(novice.in_contact_many(stamps).sum())
    assert contacts > 0
    assert len(novice.run.clutch) > len(expert.run.clutch)


def test_pick_and_place_both_hands_beads_on_posts():
    twin = DVRKTwin(task="pick-and-place", setup="B")
    run = twin.run
    truth = twin.evaluation()
    for arm in ("PSM1", "PSM3"):
        path = np.linalg.norm(np.diff(run.s_T_psm[arm][:, :3, 3], axis=0), axis=1).sum()
        assert path > 0.2, f"{arm} works too"
        jaw = run.jaw[arm]
        opens = np.sum((jaw[1:] > 0.4) & (jaw[:-1] <= 0.4))
        assert opens >= 6, "opens for every grasp and release"
    assert all(run.outcome["success"].values())
    pp = twin.task.pick_and_place
    end = twin.end_ns
    on_post = 0
    for post in pp.posts:
        for name in run.objects:
            p = truth.object_pose_s(name, end)[:3, 3]
            if np.linalg.norm(p[:2] - post.base_s[:2]) < 0.0005:
                on_post += 1
    assert on_post == 10


def test_ecm_move_changes_the_view_not_the_robot():
    move = EcmMove(t_s=10.0, duration_s=3.0, delta=(0.12, -0.08, 0.01, 0.1))
    twin = DVRKTwin(task="wire-chaser", setup="A", ecm_moves=(move,))
    truth = twin.evaluation()
    before, after = twin.epoch_ns + 9_000_000_000, twin.epoch_ns + 14_000_000_000
    assert transform_error(truth.cart_T_ecm(before), truth.cart_T_ecm(after))[0] > 0.005
    window = (twin.epoch_ns + 9_000_000_000, twin.epoch_ns + 14_000_000_000)
    events = [e for e in twin.button_events() if e.button == "camera" and window[0] <= e.stamp_ns <= window[1]]
    assert [e.state for e in events] == [1, 0]  # held down while the endoscope moves
    # the tool's pose in the cart does not depend on the endoscope
    static = DVRKTwin(task="wire-chaser", setup="A")
    a = twin.true_cart_T_psm("PSM1", after)
    b = static.true_cart_T_psm("PSM1", after)
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert rotation_angle_between(truth.ecm_T_psm("PSM1", after), static.evaluation().ecm_T_psm("PSM1", after)) > 0.01


@pytest.mark.slow
@pytest.mark.parametrize("task", ["wire-chaser", "pick-and-place"])
def test_scripts_are_reachable_in_every_setup_for_both_performers(task):
    for setup in "ABC":
        for performer in (None, NOVICE):
            kw = {} if performer is None else {"performer": performer}
            twin = DVRKTwin(task=task, setup=setup, **kw)
            # planning raises if any pose is out of reach; check the joints stay inside the limits
            for arm in twin.psm_names:
                psm = twin.cart.psm(arm)
                for k in np.linspace(0, twin.duration_ns, 60).astype(np.int64):
                    q, _ = twin.true_psm_joints(arm, twin.epoch_ns + int(k))
                    assert psm.chain.within_limits(q, tol=1e-3), (task, setup, arm, q)


def test_the_planned_trajectories_are_kept_between_processes_and_read_back_unchanged(tmp_path, monkeypatch):
    """A twin's joint trajectories (seconds of inverse kinematics) are cached on disk by the plan's
    inputs and code: read back, the same joints to the bit; a damaged entry is planned again."""
    import dataclasses

    import dvstear.sim.cache as cache
    import dvstear.sim.twin as tw

    monkeypatch.setenv("DVSTEAR_CACHE_DIR", str(tmp_path))
    twin = DVRKTwin(task="wire-chaser", setup="B", seed=11, performer=NOVICE, error_model=ErrorModel.profile("rigid"))
    t = np.linspace(0.0, twin.run.duration_s, 301)
    planned = {n: twin._make_plans()[n].spline(t) for n in ("PSM1", "PSM3")}
    (entry,) = (tmp_path / "twin-plans").glob("*.npz")
    monkeypatch.setattr(tw, "psm_ik_track", lambda *a, **k: (_ for _ in ()).throw(AssertionError("planned again")))
    again = twin._make_plans()  # from the file: no inverse kinematics
    for n, q in planned.items():
        assert np.array_equal(again[n].spline(t), q)
    assert cache._plan_cache_file(dataclasses.replace(twin, seed=12)._plan_key) != entry  # another run
    entry.write_bytes(b"not an npz")
    assert cache._plan_cache_read(twin._plan_key, again["PSM1"].t_nodes, ("PSM1", "PSM3")) is None  # planned again
    monkeypatch.setenv("DVSTEAR_CACHE_DIR", "off")
    assert cache._plan_cache_file(twin._plan_key) is None


def test_the_reported_joints_offsets_are_kept_between_processes_and_read_back_unchanged(tmp_path, monkeypatch):
    """The physics along a planned run (the reported minus the true joints, the PSMs' and the ECM's)
    is cached on disk beside the plans: read back, the same offsets to the bit without the physics;
    other endoscope moves are another entry; a damaged entry is computed again."""
    from collections import OrderedDict

    import dvstear.sim.physics as physics
    import dvstear.sim.twin as tw
    from dvstear.sim.twin import EcmMove

    monkeypatch.setenv("DVSTEAR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(tw, "_shared", OrderedDict())  # this process's shared plans, the test's own
    moves = (EcmMove(t_s=5.0, duration_s=2.0, delta=(0.05, 0.0, 0.0, 0.0)),)

    def fresh(ecm_moves=moves):
        tw._shared.clear()  # as a new process: nothing computed yet
        return DVRKTwin(task="wire-chaser", setup="A", seed=13, ecm_moves=ecm_moves)

    first = fresh()
    psm, ecm = first._reported_offsets, first._ecm_reported_offsets
    assert len(list((tmp_path / "twin-offsets").glob("*.npz"))) == 2
    with monkeypatch.context() as m:
        m.setattr(
            physics.ArmPhysics,
            "reported_joints_and_jaw",
            lambda *a, **k: (_ for _ in ()).throw(AssertionError("computed again")),
        )
        again = fresh()
        for name, (t, dq, dj) in again._reported_offsets.items():
            assert np.array_equal(t, psm[name][0]) and np.array_equal(dq, psm[name][1])
            assert np.array_equal(dj, psm[name][2])
        assert all(np.array_equal(a, b) for a, b in zip(again._ecm_reported_offsets, ecm, strict=True))
    assert fresh(())._ecm_reported_offsets[1].shape[1] == 4  # without the move: another entry
    entries = sorted((tmp_path / "twin-offsets").glob("*.npz"))
    assert len(entries) == 3
    for e in entries:
        e.write_bytes(b"not an npz")
    damaged = fresh()
    assert np.array_equal(damaged._reported_offsets["PSM1"][1], psm["PSM1"][1])  # computed again, the same


def test_the_oracles_api_correction_is_kept_between_processes_and_read_back_unchanged(tmp_path, monkeypatch):
    """The oracle's API correction (a touch session's physics) is cached on disk like the plans:
    read back, the same matrix to the bit, without the touch session; another eye, arm or endoscope
    is another entry; a damaged entry is computed again."""
    from dvstear.sim.endoscope import EndoscopeConfig
    from dvstear.sim.oracle import oracle_api_correction

    def twin(width=320, height=180):
        return DVRKTwin(task="wire-chaser", setup="A", seed=4, endoscope=EndoscopeConfig(width=width, height=height))

    monkeypatch.setenv("DVSTEAR_CACHE_DIR", str(tmp_path))
    first = oracle_api_correction(twin(), "PSM1")
    (entry,) = (tmp_path / "twin-oracle").glob("*.npy")
    with monkeypatch.context() as m:
        m.setattr(DVRKTwin, "evaluation", lambda self: (_ for _ in ()).throw(AssertionError("computed again")))
        assert np.array_equal(oracle_api_correction(twin(), "PSM1"), first)  # a new twin, from the file
    oracle_api_correction(twin(640, 360), "PSM1")
    oracle_api_correction(twin(), "PSM1", "right")
    oracle_api_correction(twin(), "PSM3")
    assert len(list((tmp_path / "twin-oracle").glob("*.npy"))) == 4
    entry.write_bytes(b"not an npy")
    assert np.array_equal(oracle_api_correction(twin(), "PSM1"), first)  # computed again, the same


def test_one_setup_joint_draw_per_robot_setup_and_session():
    """The touches and the recording of one session share their setup joints (whatever each run
    does); another session in the same setup, or another robot, draws its own."""
    rec = DVRKTwin(task="wire-chaser", setup="B", seed=6)
    touch = DVRKTwin(task="wire-chaser", setup="B", seed=6, script=("touch", "PSM1", ("m0_c0", "m0_c1", "m0_c2")))
    for arm in ("ECM", "PSM1", "PSM3"):
        np.testing.assert_array_equal(rec.suj_offsets[arm], touch.suj_offsets[arm])
    other_session = DVRKTwin(task="wire-chaser", setup="B", seed=7, robot_seed=6)
    other_robot = DVRKTwin(task="wire-chaser", setup="B", seed=6, robot_seed=8)
    assert not np.allclose(rec.suj_offsets["PSM1"], other_session.suj_offsets["PSM1"])
    assert not np.allclose(rec.suj_offsets["PSM1"], other_robot.suj_offsets["PSM1"])
