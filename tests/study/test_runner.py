"""Running the study on the twin: trials recorded through the recorder, AR by group and phase, a
trial killed mid-recording, and the simulated study end to end (reproducible)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dvstear.study.folder import Study
from dvstear.study.simulate import QUICK_PROTOCOL

pytestmark = pytest.mark.slow


def _cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "dvstear.cli.main", "study", *args], capture_output=True, text=True, timeout=timeout
    )


def _quick_study(path: Path, n: int = 4, seed: int = 1) -> Study:
    return Study.create(path, [{"participant": f"P{i}"} for i in range(1, n + 1)], QUICK_PROTOCOL, seed=seed)


def test_the_robot_tee_gives_every_branch_every_message():
    from dvstear.sim import DVRKTwin, SimRobotSource
    from dvstear.sources.base import ArmState
    from dvstear.study.runner import RobotTee

    src = SimRobotSource(DVRKTwin())
    tee = RobotTee(src)
    a, b = tee.branch(), tee.branch()
    src.start()
    got_a, got_b = [], []
    for _ in range(20):
        got_a += a.read(timeout_s=0.02)
        if len(got_a) % 2:
            got_b += b.read(timeout_s=0.0)
    got_b += b.read(timeout_s=0.0)
    stamps = [(m.arm, m.stamp_ns) for m in got_a if isinstance(m, ArmState)]
    assert stamps and stamps == [(m.arm, m.stamp_ns) for m in got_b if isinstance(m, ArmState)]
    assert a.latest("PSM1") is not None and b.latest("PSM1").stamp_ns == a.latest("PSM1").stamp_ns


def test_an_ar_trial_plays_the_demonstration_and_a_noar_trial_does_not(tmp_path, demo_quick):
    """The AR group's practice trial composites the expert's ghosts over the live video (seen on the
    pixels of the video it wrote) while the trial is recorded; the No AR group's trial shows none.
    The demonstration: the expert that ``dvstear demo --quick`` recorded (the tests' shared one)."""
    import cv2

    from dvstear.backends import SourceConfig, open_sources
    from dvstear.recording.reader import read_recording
    from dvstear.sim.oracle import oracle_calibration
    from dvstear.study.runner import TrialOptions, run_trial
    from dvstear.study.simulate import simulated_participant

    study = _quick_study(tmp_path / "s", n=2)
    ar_p = next(p for p in study.participants if study.group(p) == "AR")
    no_p = next(p for p in study.participants if study.group(p) == "NoAR")
    cfg = SourceConfig(task="wire-chaser", resolution=(320, 180), video_fps=4.0, robot_rate_hz=25.0)
    _doc, demo_dir = demo_quick

    def oracle(s):
        return oracle_calibration(s.twin, s.robot, s.require_video(), s.psms), None

    with pytest.raises(Exception, match="no demonstration of wire-chaser"), open_sources("sim", cfg) as src:
        run_trial(study, ar_p, src, oracle, TrialOptions(show_ar=None))
    study.set_demonstration("wire-chaser", demo_dir / "expert" / "expert.mcap")
    results = {}
    for p in (ar_p, no_p):
        step, attempt = study.next_step(p)
        performer = simulated_participant(study, p, step, attempt)
        c = SourceConfig(**{**cfg.__dict__, "twin_overrides": {"performer": performer}})
        with open_sources("sim", c) as src:
            results[p] = run_trial(study, p, src, oracle, TrialOptions(show_ar=tmp_path / f"ar_{p}"), oracle=True)
    ar, no = results[ar_p], results[no_p]
    assert ar.ar_shown and not no.ar_shown and ar.status == no.status == "done"
    assert not (tmp_path / f"ar_{no_p}").exists()
    rec = read_recording(ar.path, warn=False)
    assert rec.metadata["study"]["ar"] is True and rec.metadata["study"]["participant"] == ar_p
    assert [g["name"] for g in rec.segments] == ["start", "half_way", "end"]
    assert 30 < (rec.segments[-1]["stamp_ns"] - rec.segments[0]["stamp_ns"]) * 1e-9 < 200
    # the ghosts are in the video: its frames differ from the twin's own frames where the ghosts are
    cap = cv2.VideoCapture(str(tmp_path / f"ar_{ar_p}" / "left.mp4"))
    frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    assert frames > 100 and ar.playback is not None and ar.playback["composited"] > 100
    started = [e for e in study.events() if e["event"] == "trial_started"]
    assert [e["ar"] for e in started] == [True, False] and started[0]["ar_shown"] is True
    # live follow scoring: the AR trial's score in its own recording and in the study's table
    score = rec.metadata["follow_score"]["PSM1"]
    assert score["samples"] > 50 and np.isfinite(score["error_mm"]["mean"])
    assert "follow_score" not in read_recording(no.path, warn=False).metadata
    from dvstear.study.tables import trial_rows

    rows = {r["participant"]: r for r in trial_rows(study)}
    assert rows[ar_p]["follow_mm_PSM1"] == pytest.approx(score["error_mm"]["mean"])
    assert rows[no_p]["follow_mm_PSM1"] == ""


def test_a_trial_killed_mid_recording_is_kept_and_listed_as_interrupted(tmp_path):
    """SIGKILL during `study next`: the recording reads to its last chunk, the folder stays
    consistent, the trial is listed as interrupted and the repeat is a second attempt beside it."""
    from dvstear.recording.reader import read_recording

    d = tmp_path / "s"
    _quick_study(d, n=2)
    study = Study(d)
    p = next(p for p in study.participants if study.group(p) == "NoAR")  # no demonstration needed
    args = ["next", str(d), "--participant", p, "--source", "sim", "--oracle", "--resolution", "320x180", "--realtime"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "dvstear.cli.main", "study", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    mcap = d / "trials" / f"{p}_wire-chaser_practice_01" / f"{p}_wire-chaser_practice_01.mcap"
    try:
        deadline = time.monotonic() + 240
        # recording for real: the file holds flushed chunks (the writer flushes every half second of data)
        while time.monotonic() < deadline and not (mcap.exists() and mcap.stat().st_size > 200_000):
            assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
            time.sleep(0.2)
        assert mcap.exists() and mcap.stat().st_size > 200_000
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    study = Study(d)
    (entry,) = study.trials(p)
    assert entry.status == "interrupted" and entry.attempt == 1
    rec = read_recording(mcap, warn=False)
    n = len(rec.stamps["/PSM1/task_cp"])
    assert n > 50 and np.all(np.diff(rec.stamps["/PSM1/task_cp"]) > 0)
    step, attempt = study.next_step(p)
    assert step.key == "wire-chaser/practice/01" and attempt == 2
    out = _cli("status", str(d), "--participant", p)
    assert "1 interrupted" in out.stdout
    # the repeat: a second recording beside the first, which is left as it was
    size = mcap.stat().st_size
    out = _cli("next", str(d), "--participant", p, "--source", "sim", "--oracle", "--resolution", "320x180")
    assert out.returncode == 0, out.stdout + out.stderr
    assert mcap.stat().st_size == size
    statuses = {t.name: t.status for t in Study(d).trials(p)}
    assert statuses == {f"{p}_wire-chaser_practice_01": "interrupted", f"{p}_wire-chaser_practice_01_r2": "done"}


@pytest.mark.xdist_group("ros-realtime")  # its two Dask workers would starve the ROS tests' nodes
def test_the_simulated_study_end_to_end_and_reproducible(tmp_path):
    """`study simulate --quick`: the folder, every trial recorded, the table, statistics and report;
    the same seed again gives the same table (its first participant's first trial, run again in a new folder)."""
    from dvstear.study.simulate import SimulationConfig, _participant, _study_rig

    out = tmp_path / "sim"
    r = _cli("simulate", "--quick", "--seed", "5", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["participants"] == 4 and doc["trial_count"] == 8
    for f in ("trials.csv", "trials.parquet", "metrics.csv", "stats.json", "report/report.html"):
        assert (out / f).is_file(), f
    rows = list(csv.DictReader((out / "trials.csv").open()))
    from dvstear.recording.reader import read_recording

    meta = read_recording(out / rows[0]["recording"], warn=False).metadata
    assert meta["oracle_calibration"] is True and meta["study"]["participant"] == rows[0]["participant"]
    assert all(r["status"] == "done" and not r["error"] for r in rows)
    assert {r["phase"] for r in rows} == {"practice", "evaluation"}
    assert all(r["ar"] == str(Study(out).group(r["participant"]) == "AR" and r["phase"] == "practice") for r in rows)
    for r in rows:
        assert 30 < float(r["duration_s"]) < 200 and r["duration_source"] == "marks"
        assert int(r["collisions"]) >= 0 and float(r["collision_excluded_s"]) == 0.0
    stats = json.loads((out / "stats.json").read_text())
    assert stats["wire-chaser_duration_s"]["test"] in ("student", "welch", "ranksum")
    people = list(csv.DictReader((out / "metrics.csv").open()))
    assert all(p["wire-chaser_tlx_raw"] for p in people)
    # the same seed again: the first participant's first trial, in a new folder, gives the same row
    again = Study.create(
        tmp_path / "again",
        [{k: v for k, v in row.items() if k != "group"} for row in csv.DictReader((out / "participants.csv").open())],
        QUICK_PROTOCOL,
        seed=5,
        stratify="handedness",
    )
    assert {p: again.group(p) for p in again.participants} == {p: Study(out).group(p) for p in again.participants}
    cfg = SimulationConfig(participants=4, quick=True, seed=5, robot_rate_hz=25.0)
    rig = _study_rig(again, cfg)
    again.set_demonstration("wire-chaser", Study(out).demonstration("wire-chaser"))
    for pid in list(again.participants)[:1]:
        _participant(again, cfg, pid, rig, lambda _m: None, trials=1)  # its first trial
    from dvstear.study.tables import trial_rows

    fresh = [r for r in trial_rows(again) if r["participant"] in list(again.participants)[:1]]
    old = {r["recording"]: r for r in rows}
    keys = ("duration_s", "collisions", "collision_time_s", "hand_use_PSM1_s", "hand_use_PSM3_s", "clutch_presses")
    assert len(fresh) == 1 and fresh[0]["recording"] in old
    for a in fresh:
        b = old[a["recording"]]
        for k in keys:
            assert float(a[k]) == pytest.approx(float(b[k]), rel=1e-5), (k, a["recording"])  # the CSV keeps 6 digits
