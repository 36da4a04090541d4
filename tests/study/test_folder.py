"""The study folder: protocol, balanced seeded assignment, schedules, attempts kept, a killed trial."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter

import pytest

from dvstear.study.folder import Study, StudyError
from dvstear.study.protocol import PAPER_PROTOCOL, ProtocolError, assign_groups, protocol_from_dict, schedule


def test_the_papers_protocol_schedules_ar_by_group_and_phase():
    proto = protocol_from_dict(PAPER_PROTOCOL)
    ar = schedule(proto, "AR")
    no = schedule(proto, "NoAR")
    assert len(ar) == len(no) == 2 * (5 + 1 + 5 + 1)
    trials = [s for s in ar if s.kind == "trial"]
    assert [s.ar for s in trials if s.phase == "practice"] == [True] * 10
    assert not any(s.ar for s in trials if s.phase == "evaluation")
    assert not any(s.ar for s in no)  # the No AR group never sees the ghosts
    assert [s.kind for s in ar[:12]] == ["trial"] * 5 + ["break"] + ["trial"] * 5 + ["questionnaire"]
    assert ar[5].minutes == 5.0 and ar[0].trial_name("P07") == "P07_wire-chaser_practice_01"
    assert ar[0].trial_name("P07", 2) == "P07_wire-chaser_practice_01_r2"
    with pytest.raises(ProtocolError, match="no group 'Control'"):
        schedule(proto, "Control")


def test_bad_protocols_say_what_is_wrong():
    with pytest.raises(ProtocolError, match="two distinct names"):
        protocol_from_dict({"groups": ["AR"], "tasks": []})
    bad = {"groups": ["AR", "NoAR"], "tasks": [{"task": "wire-chaser", "phases": [{"name": "practice", "trials": 0}]}]}
    with pytest.raises(ProtocolError, match="trials: a positive integer"):
        protocol_from_dict(bad)
    bad["tasks"][0]["phases"] = [{"name": "practice", "trials": 2, "ar": ["Control"]}]
    with pytest.raises(ProtocolError, match="ar: a list of the protocol's groups"):
        protocol_from_dict(bad)


def test_assignment_is_balanced_reproducible_and_stratified():
    ids = [f"P{i:02d}" for i in range(1, 25)]
    a = assign_groups(ids, ["AR", "NoAR"], seed=3)
    assert a == assign_groups(ids, ["AR", "NoAR"], seed=3)  # the same seed, the same groups
    assert a != assign_groups(ids, ["AR", "NoAR"], seed=4)
    assert Counter(a.values()) == {"AR": 12, "NoAR": 12}
    odd = assign_groups(ids[:23], ["AR", "NoAR"], seed=3)
    assert sorted(Counter(odd.values()).values()) == [11, 12]
    hand = {p: ("left" if i < 6 else "right") for i, p in enumerate(ids)}
    s = assign_groups(ids, ["AR", "NoAR"], seed=5, strata=hand)
    for side, n in (("left", 6), ("right", 18)):
        c = Counter(s[p] for p in ids if hand[p] == side)
        assert sum(c.values()) == n and abs(c["AR"] - c["NoAR"]) <= 1
    assert Counter(s.values()) == {"AR": 12, "NoAR": 12}


def test_a_study_folder_keeps_every_attempt_and_lists_a_killed_trial(tmp_path):
    people = [
        {"participant": f"P{i:02d}", "handedness": "left" if i % 4 == 0 else "right", "age": str(20 + i)}
        for i in range(1, 9)
    ]
    study = Study.create(tmp_path / "s", people, seed=1, stratify="handedness")
    with pytest.raises(StudyError, match="never overwritten"):
        Study.create(tmp_path / "s", people, seed=1)
    again = Study(tmp_path / "s")
    assert {p: r["group"] for p, r in again.participants.items()} == {
        p: r["group"] for p, r in study.participants.items()
    }
    assert again.participants["P03"]["age"] == "23"
    p = "P01"
    step, attempt = study.next_step(p)
    assert step.key == "wire-chaser/practice/01" and attempt == 1
    assert step.ar == (study.group(p) == "AR")
    name = step.trial_name(p, attempt)
    study.log("trial_started", p, step=step.key, attempt=attempt, recording=name, ar=step.ar, pid=os.getpid())
    study.log("trial_interrupted", p, step=step.key, attempt=attempt, recording=name)
    step2, attempt2 = study.next_step(p)
    assert step2.key == step.key and attempt2 == 2  # repeated, the first attempt kept
    study.log("trial_started", p, step=step.key, attempt=2, recording=step.trial_name(p, 2), ar=step.ar)
    study.log("trial_done", p, step=step.key, attempt=2, recording=step.trial_name(p, 2))
    assert study.next_step(p)[0].key == "wire-chaser/practice/02"
    statuses = {t.name: t.status for t in study.trials(p)}
    assert statuses == {"P01_wire-chaser_practice_01": "interrupted", "P01_wire-chaser_practice_01_r2": "done"}
    # a trial whose process was killed: started by a process that no longer exists, never finished
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    study.log("trial_started", "P02", step="wire-chaser/practice/01", attempt=1, recording="P02_x", pid=child.pid)
    assert [t.status for t in study.trials("P02")] == ["interrupted"]
    # a line cut by a crash in the middle of writing it does not hide the events before it
    with (study.path / "log.jsonl").open("a") as f:
        f.write('{"event": "trial_do')
    assert len(study.events()) == 5


@pytest.mark.slow
def test_the_cli_creates_a_study_and_reports_where_everyone_stands(tmp_path):
    d = tmp_path / "study"

    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "dvstear.cli.main", "study", *args], capture_output=True, text=True, timeout=60
        )

    out = run("init", str(d), "--participants", "24", "--seed", "7")
    assert out.returncode == 0, out.stderr
    assert "24 participants, AR 12, NoAR 12" in out.stdout
    doc = json.loads(run("status", str(d), "--json").stdout)
    assert len(doc) == 24 and all(v["next"]["step"] == "wire-chaser/practice/01" for v in doc.values())
    ar = [p for p, v in doc.items() if v["group"] == "AR"]
    assert all(doc[p]["next"]["ar"] for p in ar)
    text = run("status", str(d), "--participant", ar[0]).stdout
    assert "pick-and-place/nasa-tlx" in text and "(AR)" in text
    again = run("init", str(d), "--participants", "24")
    assert again.returncode != 0 and "never overwritten" in again.stderr


def test_nasa_tlx_raw_and_weighted_and_stored_once(tmp_path):
    from dvstear.study.tlx import PAIRS, TlxError, tlx_scores

    ratings = {"mental": 70, "physical": 20, "temporal": 50, "performance": 30, "effort": 60, "frustration": 40}
    # the participant always picks the first of each pair: weights 5, 4, 3, 2, 1, 0
    choices = [a for a, _b in PAIRS]
    s = tlx_scores(ratings, choices)
    assert s["raw"] == pytest.approx(270 / 6)
    assert s["weights"] == {"mental": 5, "physical": 4, "temporal": 3, "performance": 2, "effort": 1, "frustration": 0}
    assert s["weighted"] == pytest.approx((5 * 70 + 4 * 20 + 3 * 50 + 2 * 30 + 1 * 60) / 15)
    with pytest.raises(TlxError, match="0 to 100"):
        tlx_scores({**ratings, "effort": 120})
    with pytest.raises(TlxError, match="answered 'effort'"):
        tlx_scores(ratings, ["effort", *choices[1:]])
    study = Study.create(tmp_path / "s", [{"participant": "P1"}, {"participant": "P2"}], seed=0)
    study.record_tlx("P1", "wire-chaser", ratings, choices)
    assert "wire-chaser/nasa-tlx" in study.done_steps("P1")
    with pytest.raises(StudyError, match="never overwritten"):
        study.record_tlx("P1", "wire-chaser", ratings, choices)


@pytest.mark.slow
def test_the_coordinators_entries_through_the_cli(tmp_path):
    from dvstear.study.tlx import PAIRS

    d = tmp_path / "s"
    Study.create(d, [{"participant": "P1"}, {"participant": "P2"}], seed=0)

    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "dvstear.cli.main", "study", *args], capture_output=True, text=True, timeout=60
        )

    ratings = "mental=70,physical=20,temporal=50,performance=30,effort=60,frustration=40"
    out = run(
        "tlx",
        str(d),
        "--participant",
        "P1",
        "--task",
        "wire-chaser",
        "--ratings",
        ratings,
        "--choices",
        ",".join(a for a, _b in PAIRS),
    )
    assert out.returncode == 0, out.stderr
    assert "raw 45.0, weighted 46.7" in out.stdout
    bad = run("tlx", str(d), "--participant", "P2", "--task", "wire-chaser", "--ratings", "mental=70")
    assert bad.returncode != 0 and "missing" in bad.stderr
    nope = run("success", str(d), "--participant", "P1", "--trial", "P1_x", "--posts", "F1=1")
    assert nope.returncode != 0 and "no trial 'P1_x'" in nope.stderr
