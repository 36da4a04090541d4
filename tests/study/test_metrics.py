"""A trial's metrics from its recording, against the twin's truth: a novice's wire-chaser run."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.recording.reader import read_recording
from dvstear.sim import DVRKTwin
from dvstear.study.metrics import _speed, contacts, trial_metrics


@pytest.fixture(scope="module")
def novice_run(tmp_path_factory):
    from dvstear.cli.main import main

    out = tmp_path_factory.mktemp("metrics") / "novice.mcap"
    # a study trial: started and ended by the camera pedal (the twin's operator taps it at the start,
    # half-way and at the end of the run)
    args = ["record", "--source", "sim", "--oracle", "--performer", "novice", "--seed", "3", "--resolution", "320x180"]
    args += ["--pedal-control", "camera", "--duration", "120"]
    assert main([*args, "--out", str(out)]) == 0
    rec = read_recording(out, warn=False)
    twin = DVRKTwin.from_description(rec.metadata["twin"], DVRKTwin(task="wire-chaser").task)
    return rec, twin


@pytest.mark.slow
def test_metrics_agree_with_the_twins_truth(novice_run):
    rec, twin = novice_run
    m = trial_metrics(rec)
    truth = twin.evaluation()
    assert m["duration_source"] == "marks"
    t0, t1 = m["start_ns"], m["end_ns"]
    # the marks are the script's own pedal taps: the duration to the sample (10 ms)
    taps = twin.run.camera_taps
    true_duration = taps[-1] - taps[0]
    assert m["duration_s"] == pytest.approx(true_duration, abs=0.02)
    # collisions: the twin's true contact state sampled every 10 ms, debounced the same way
    grid = np.arange(t0, t1 + 1, 10_000_000, dtype=np.int64)
    closed = truth.in_contact_many(grid)
    got = m["collisions"]
    assert got is not None
    # where the sensor's stream had gaps (the emulated Arduino falls behind a twin running faster
    # than real time), the truth is left out the same way
    excluded = [(t0 + int(a * 1e9), t0 + int(b * 1e9)) for a, b in got["excluded"]]
    ref = contacts(grid, closed, t0, t1, gaps=excluded)
    # measured: 61.5 s of the 71 s run excluded (the emulated sensor's line goes silent for seconds
    # while the twin runs about twice as fast as real time; a real-time twin keeps it whole: the
    # hour's soak in BENCHMARKS.md); the comparison is over what the recording does cover
    assert got["excluded_s"] < m["duration_s"] - 5.0 and ref["count"] >= 2
    # the sensor's 10 ms ticks against the true state: a contact edge can move by a tick, so two
    # contacts just the debounce apart can be one or two (measured: 20 or 21 of 21 over two runs)
    assert abs(got["count"] - ref["count"]) <= max(1, round(0.05 * ref["count"])), (got["segments"], ref["segments"])
    assert got["total_s"] == pytest.approx(ref["total_s"], abs=0.02 * ref["count"] + 0.02)
    # hand use: the same speed rule on the true tool poses, at the recorded stamps. The reported
    # kinematics move more than the tools (metrics' docstring): measured PSM1 54 s against 40 s
    # true, PSM3 0 s against 0 s, the balance 54 s against 40 s. (51 s against 42 s before the twin's
    # backlash became a dead band the motor crosses at each reversal while the link waits: the
    # reported joints jump by the band there, and this novice's slow, wavering PSM1, moving at 3 to
    # 5 mm/s, crosses the 3 mm/s threshold on those jumps.)
    use = {}
    for psm in ("PSM1", "PSM3"):
        st, _ = rec.s_T_psm(psm)
        true = truth.s_T_psm_many(psm, st)
        v = _speed(st, true, m["hand_use_window_s"])
        sel = (st >= t0) & (st <= t1)
        dt = np.diff(st[sel], append=st[sel][-1]) * 1e-9
        use[psm] = float(dt[v[sel] > m["hand_use_threshold_mps"]].sum())
    assert m["hand_use_s"]["PSM1"] == pytest.approx(use["PSM1"], rel=0.45)
    assert m["hand_balance_s"] == pytest.approx(abs(use["PSM1"] - use["PSM3"]), rel=0.45)
    assert m["hand_use_s"]["PSM1"] > 2.5 * m["hand_use_s"]["PSM3"]  # the wire chaser is one-handed
    # clutch presses: the script's, within the trial
    presses = sum(1 for on, _off in twin.run.clutch if t0 <= twin.epoch_ns + on * 1e9 <= t1)
    assert m["clutch_presses"] == presses and presses > 0


def test_a_sensor_gap_is_excluded_and_reported():
    st = np.arange(0, 2_000_000_000, 10_000_000, dtype=np.int64)
    closed = ((st > 200_000_000) & (st < 600_000_000)) | ((st > 1_000_000_000) & (st < 1_400_000_000))
    # the sensor silent from 0.5 to 1.2 s: the first contact is cut, the second starts at the gap's end
    r = contacts(st, closed, 0, int(st[-1]), gaps=[(500_000_000, 1_200_000_000)])
    assert r["count"] == 2 and r["gaps"] == 1 and r["excluded_s"] == pytest.approx(0.7)
    assert r["total_s"] == pytest.approx(0.29 + 0.2, abs=0.011)
    # chatter: contacts 30 ms apart are one, 100 ms apart are two
    chatter = np.zeros_like(st, dtype=bool)
    chatter[10:20] = chatter[23:30] = chatter[40:45] = True
    assert contacts(st, chatter, 0, int(st[-1]))["count"] == 2


def test_without_marks_the_duration_comes_from_the_task_region(novice_run):
    rec, twin = novice_run
    rec.segments.clear()
    m = trial_metrics(rec, twin.task)
    assert m["duration_source"] == "task_region" and "no start/end marks" in m["notes"][0]
    assert 0.5 * twin.duration_ns * 1e-9 < m["duration_s"] <= twin.duration_ns * 1e-9 + 0.01
    with pytest.raises(ValueError, match="no task"):
        trial_metrics(rec)
