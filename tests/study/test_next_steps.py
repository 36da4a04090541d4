"""`study next` on the steps that are not trials: the break's countdown and the NASA-TLX asked at the
console's side monitor (the trials themselves: test_runner.py)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from dvstear.study.folder import Study, StudyError
from dvstear.study.simulate import QUICK_PROTOCOL
from dvstear.study.tlx import PAIRS


def _at_break(tmp_path) -> Study:
    study = Study.create(tmp_path / "s", [{"participant": "P1"}, {"participant": "P2"}], QUICK_PROTOCOL, seed=0)
    step, attempt = study.next_step("P1")
    name = step.trial_name("P1", attempt)
    study.log("trial_started", "P1", step=step.key, attempt=attempt, recording=name, ar=step.ar)
    study.log("trial_done", "P1", step=step.key, attempt=attempt, recording=name)
    assert study.next_step("P1")[0].kind == "break"
    return study


def test_a_break_counts_down_its_minutes_then_is_logged(tmp_path):
    from dvstear.study.runner import run_break

    study = _at_break(tmp_path)
    with pytest.raises(StudyError, match="not a break"):
        run_break(study, "P2")  # P2's next step is a trial
    now = [0.0]
    ticks = []

    def sleep(s: float) -> None:  # a clock of our own: the test does not wait five minutes
        now[0] += s

    step = run_break(
        study, "P1", tick=lambda left, total: ticks.append((left, total)), sleep=sleep, clock=lambda: now[0]
    )
    assert step.key == "wire-chaser/break" and now[0] == pytest.approx(300.0)
    assert ticks[0] == (300.0, 300.0) and len(ticks) == 300
    done = [e for e in study.events() if e["event"] == "break_done"]
    assert done[0]["waited"] is True
    assert study.next_step("P1")[0].key == "wire-chaser/evaluation/01"


def test_study_next_logs_a_break_not_waited_and_says_what_comes_next(tmp_path):
    study = _at_break(tmp_path)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "dvstear.cli.main",
            "study",
            "next",
            str(study.path),
            "--participant",
            "P1",
            "--no-wait",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert "next wire-chaser/break, a break" in out.stdout and "not waited" in out.stdout
    assert [e["waited"] for e in Study(study.path).events() if e["event"] == "break_done"] == [False]
    # the next step is a trial: no robot is assumed (never the twin by default)
    out = subprocess.run(
        [sys.executable, "-m", "dvstear.cli.main", "study", "next", str(study.path), "--participant", "P1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode != 0 and "a trial needs --source" in out.stderr


def test_the_nasa_tlx_is_asked_at_the_terminal(tmp_path, monkeypatch, capsys):
    from dvstear.cli.study import _next_questionnaire

    study = Study.create(tmp_path / "s", [{"participant": "P1"}, {"participant": "P2"}], QUICK_PROTOCOL, seed=0)
    # six ratings (one typed wrong first), then the first of each pair, typed by its first letters
    answers = iter(["70", "lots", "20", "50", "30", "60", "40", *[a[:3] for a, _b in PAIRS]])
    monkeypatch.setattr("builtins.input", lambda _prompt: next(answers))
    args = argparse.Namespace(participant="P1", source="ros1")
    assert _next_questionnaire(study, args, "wire-chaser", interactive=True) == 0
    doc = json.loads((study.path / "questionnaires" / "P1_wire-chaser_nasa-tlx.json").read_text())
    assert doc["ratings"] == {
        "mental": 70.0,
        "physical": 20.0,
        "temporal": 50.0,
        "performance": 30.0,
        "effort": 60.0,
        "frustration": 40.0,
    }
    assert doc["weights"]["mental"] == 5 and doc["weighted"] == pytest.approx((350 + 80 + 150 + 60 + 60) / 15)
    assert "a number from 0 to 100" in capsys.readouterr().out
    # not on a terminal: it says how to enter the answers instead of guessing them
    assert _next_questionnaire(study, argparse.Namespace(participant="P2", source=None), "wire-chaser", False) == 0
    assert "dvstear study tlx" in capsys.readouterr().out
    assert not (study.path / "questionnaires" / "P2_wire-chaser_nasa-tlx.json").exists()
