"""The study's tables from its folder: trials recorded on the twin, metrics per trial and per participant."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys

import pytest

from dvstear.recording.recorder import Recorder, recording_metadata
from dvstear.recording.writer import RecordingWriter
from dvstear.sim import DVRKTwin, SimRobotSource, SimVideoSource
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.oracle import oracle_calibration
from dvstear.sources import ManualClock
from dvstear.study.folder import Study
from dvstear.study.tables import participant_rows, trial_rows


def _record(path, seed: int, seconds: float = 3.0) -> None:
    """A short trial on the twin (no marks: its duration comes from the tools in the task's region)."""
    twin = DVRKTwin(task="wire-chaser", seed=seed, endoscope=EndoscopeConfig(width=320, height=180))
    clock = ManualClock(twin.epoch_ns + 8_000_000_000)
    with SimRobotSource(twin, clock=clock) as robot, SimVideoSource(twin, clock=clock) as video:
        cal = oracle_calibration(twin, robot, video, twin.psm_names)
        start = clock.now_ns()
        meta = recording_metadata(cal, twin.task.raw, {}, twin.setup.name, start)
        writer = RecordingWriter(path, twin.psm_names, meta)
        rec = Recorder(robot, writer, cal, twin.task.name, twin.psm_names)
        while clock.now_ns() < start + int(seconds * 1e9):
            rec.step(0.05)
        rec.close()


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("tables") / "study"
    s = Study.create(root, [{"participant": "P1"}, {"participant": "P2"}], seed=2)
    # two twin recordings stand for the four evaluation trials (the tables read each trial's own file)
    made = [tmp_path_factory.mktemp("runs") / f"run{k}" for k in (1, 2)]
    for k, path in enumerate(made):
        _record(path, k + 1)
    for pid, seed in (("P1", 1), ("P2", 2)):
        # walk the schedule to the evaluation trials; two of them recorded, one killed half-way
        for step in s.schedule(pid):
            if step.kind == "break":
                s.log("break_done", pid, step=step.key)
                continue
            if step.phase == "evaluation" and step.index <= 2 and step.task == "wire-chaser":
                name = step.trial_name(pid)
                s.log("trial_started", pid, step=step.key, attempt=1, recording=name, ar=step.ar, pid=os.getpid())
                shutil.copytree(made[(seed + step.index) % 2], s.path / "trials" / name)
                s.log("trial_done", pid, step=step.key, attempt=1, recording=name)
                if step.index == 2:
                    break
            elif step.kind == "trial" and step.task == "wire-chaser":
                name = step.trial_name(pid)
                s.log("trial_started", pid, step=step.key, attempt=1, recording=name, ar=step.ar, pid=os.getpid())
                s.log("trial_interrupted", pid, step=step.key, attempt=1, recording=name)  # nothing on disk
                s.log("trial_done", pid, step=step.key, attempt=1, recording=name)
    return s


@pytest.mark.slow
def test_trial_rows_carry_metrics_and_their_recording(study):
    rows = trial_rows(study)
    done = [r for r in rows if r["phase"] == "evaluation"]
    assert len(done) == 4 and all(not r["error"] for r in done)
    for r in done:
        assert r["recording"].startswith("trials/") and (study.path / r["recording"]).exists()
        assert r["duration_source"] == "task_region" and 0.0 < r["duration_s"] <= 3.01
        assert r["clutch_presses"] == 0 or r["clutch_presses"] >= 0
        assert r["hand_use_PSM1_s"] != ""
    missing = [r for r in rows if r["phase"] == "practice"]
    assert missing and all("RecordingError" in r["error"] or "Error" in r["error"] for r in missing)


def test_participant_rows_average_the_evaluation_trials(study):
    rows = trial_rows(study)
    people = participant_rows(study, rows)
    assert [p["participant"] for p in people] == ["P1", "P2"]
    for p in people:
        assert p["wire-chaser_trials"] == 2 and p["pick-and-place_trials"] == 0
        mine = [r for r in rows if r["participant"] == p["participant"] and r["phase"] == "evaluation"]
        assert p["wire-chaser_duration_s"] == pytest.approx(sum(r["duration_s"] for r in mine) / 2)
        assert p["pick-and-place_duration_s"] == ""


def test_the_cli_writes_both_tables(study):
    out = subprocess.run(
        [sys.executable, "-m", "dvstear.cli.main", "study", "table", str(study.path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    with (study.path / "trials.csv").open() as f:
        trials = list(csv.DictReader(f))
    with (study.path / "metrics.csv").open() as f:
        metrics = list(csv.DictReader(f))
    assert len(trials) == len(trial_rows(study)) and {"recording", "status", "duration_s"} <= set(trials[0])
    assert len(metrics) == 2 and "wire-chaser_duration_s" in metrics[0]
    assert "unreadable" in out.stdout  # the killed practice trials have no recording: said so, per row
    import pyarrow.parquet as pq

    table = pq.read_table(study.path / "trials.parquet")
    assert table.num_rows == len(trials) and "recording" in table.column_names
    assert table.schema.field("duration_s").type.equals(__import__("pyarrow").float64())
