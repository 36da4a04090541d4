"""A study folder: created once by the coordinator, then every trial goes into it.

Layout::

    study/
      study.yaml         the protocol (a copy: the study keeps the one it ran), seed, stratification
      participants.csv   participant, group, then the demographic fields (handedness, age, ...)
      log.jsonl          append-only: one line per event (a trial started, done, interrupted; a
                         break; a questionnaire), each written and synced before the next begins
      trials/            one recording per trial: <participant>_<task>_<phase>_<trial>[_r<attempt>]
      questionnaires/    NASA-TLX answers, per participant and task

Nothing is overwritten: a trial that is repeated gets the next attempt number and both are kept; a
trial started and never finished (the process killed) is listed as interrupted, its recording kept.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from dvstear.errors import DvstearError
from dvstear.study.protocol import (
    PAPER_PROTOCOL,
    Protocol,
    Step,
    assign_groups,
    protocol_from_dict,
    schedule,
)
from dvstear.yamlfile import safe_load

__all__ = ["Study", "StudyError", "TrialEntry"]


class StudyError(DvstearError):
    """A study folder that is missing, malformed, or asked for something its protocol does not have."""


@dataclass(frozen=True)
class TrialEntry:
    participant: str
    step: str  # Step.key
    attempt: int
    name: str  # the recording's name in trials/
    status: str  # done, interrupted, running
    ar: bool


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class Study:
    """An existing study folder (:meth:`create` makes one)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        f = self.path / "study.yaml"
        if not f.is_file():
            raise StudyError(f"{self.path}: not a study folder (no study.yaml); create one with `dvstear study init`")
        try:
            doc = safe_load(f.read_text()) or {}
        except yaml.YAMLError as exc:
            raise StudyError(f"{f}: not valid YAML ({exc})") from exc
        self.doc = doc
        self.protocol: Protocol = protocol_from_dict(doc.get("protocol"), source=str(f))
        self.seed = int(doc.get("seed", 0))
        self.participants = self._read_participants()

    # --- creation ---------------------------------------------------------------------------

    @staticmethod
    def create(
        path: str | os.PathLike[str],
        participants: Sequence[dict[str, str]],
        protocol: dict[str, Any] | None = None,
        seed: int = 0,
        stratify: str | None = None,
    ) -> Study:
        """Make the folder: the protocol, the participants assigned to groups (seeded, balanced)."""
        root = Path(path)
        if (root / "study.yaml").exists():
            raise StudyError(f"{root} is already a study folder: it is never overwritten")
        proto = protocol_from_dict(protocol or PAPER_PROTOCOL)
        ids = [str(p["participant"]) for p in participants]
        if not ids:
            raise StudyError("a study needs participants")
        strata = None
        if stratify:
            missing = [p["participant"] for p in participants if not str(p.get(stratify, "")).strip()]
            if missing:
                raise StudyError(f"stratifying by {stratify!r}: no {stratify} for {missing}")
            strata = {str(p["participant"]): str(p[stratify]).strip().lower() for p in participants}
        groups = assign_groups(ids, proto.groups, seed, strata)
        root.mkdir(parents=True, exist_ok=True)
        (root / "trials").mkdir(exist_ok=True)
        (root / "questionnaires").mkdir(exist_ok=True)
        fields = ["participant", "group"] + sorted({k for p in participants for k in p} - {"participant", "group"})
        with (root / "participants.csv").open("w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            for p in participants:
                w.writerow({**{k: p.get(k, "") for k in fields}, "group": groups[str(p["participant"])]})
        doc = {"created": _now(), "seed": seed, "stratify": stratify, "protocol": proto.raw}
        tmp = root / ".study.yaml.tmp"
        tmp.write_text(yaml.safe_dump(doc, sort_keys=False))
        os.replace(tmp, root / "study.yaml")  # last: a folder with study.yaml is complete
        (root / "log.jsonl").touch()
        return Study(root)

    def _read_participants(self) -> dict[str, dict[str, str]]:
        f = self.path / "participants.csv"
        if not f.is_file():
            raise StudyError(f"{self.path}: participants.csv missing")
        with f.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        out = {}
        for r in rows:
            if r.get("group") not in self.protocol.groups:
                raise StudyError(f"{f}: participant {r.get('participant')} in unknown group {r.get('group')!r}")
            out[r["participant"]] = r
        return out

    # --- the log ----------------------------------------------------------------------------

    def log(self, event: str, participant: str, **data: Any) -> None:
        """Append one event, synced to disk before returning (a killed process loses nothing logged)."""
        line = json.dumps({"time": _now(), "event": event, "participant": participant, **data})
        with (self.path / "log.jsonl").open("a", encoding="utf-8") as f:
            f.write(line + "\n")
            f.flush()
            os.fsync(f.fileno())

    def events(self) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        f = self.path / "log.jsonl"
        if not f.is_file():
            return out
        for line in f.read_text(encoding="utf-8").splitlines():
            if not line.strip():
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line cut by a crash mid-write: the event before it stands
        return out

    # --- where each participant stands ----------------------------------------------------------

    def group(self, participant: str) -> str:
        if participant not in self.participants:
            raise StudyError(f"no participant {participant!r} in {self.path} (there are {len(self.participants)})")
        return self.participants[participant]["group"]

    def schedule(self, participant: str) -> list[Step]:
        return schedule(self.protocol, self.group(participant))

    def trials(self, participant: str | None = None) -> list[TrialEntry]:
        """Every trial attempt started, with its status (done, interrupted, running)."""
        started: dict[str, dict[str, Any]] = {}
        status: dict[str, str] = {}
        for e in self.events():
            if participant is not None and e.get("participant") != participant:
                continue
            name = e.get("recording")
            if e["event"] == "trial_started" and name:
                started[name] = e
                status[name] = "running"
            elif e["event"] in ("trial_done", "trial_interrupted") and name in status:
                status[name] = "done" if e["event"] == "trial_done" else "interrupted"
        out = []
        for name, e in started.items():
            st = status[name]
            if st == "running" and not self._is_current(e):
                st = "interrupted"  # started, never finished, and nothing runs it now (the process died)
            out.append(TrialEntry(e["participant"], e["step"], int(e.get("attempt", 1)), name, st, bool(e.get("ar"))))
        return out

    def _is_current(self, event: dict[str, Any]) -> bool:
        pid = event.get("pid")
        if not isinstance(pid, int) or pid == os.getpid():
            return False
        try:
            os.kill(pid, 0)
        except OSError:
            return False
        return True

    def done_steps(self, participant: str) -> set[str]:
        done = {t.step for t in self.trials(participant) if t.status == "done"}
        for e in self.events():
            if e.get("participant") == participant and e["event"] in ("break_done", "questionnaire_done"):
                done.add(e["step"])
        return done

    def next_step(self, participant: str) -> tuple[Step, int] | None:
        """The participant's next step and its attempt number; None when the session is complete."""
        done = self.done_steps(participant)
        attempts: dict[str, int] = {}
        for t in self.trials(participant):
            attempts[t.step] = max(attempts.get(t.step, 0), t.attempt)
        for step in self.schedule(participant):
            if step.key not in done:
                return step, attempts.get(step.key, 0) + 1
        return None

    def record_tlx(
        self, participant: str, task: str, ratings: dict[str, float], choices: Sequence[str] | None = None
    ) -> dict[str, Any]:
        """Store a NASA-TLX (raw and weighted, :mod:`dvstear.study.tlx`) for the task's questionnaire step."""
        from dvstear.study.tlx import tlx_scores

        step = next((s for s in self.schedule(participant) if s.kind == "questionnaire" and s.task == task), None)
        if step is None:
            raise StudyError(f"the protocol has no questionnaire for task {task!r}")
        scores = tlx_scores(ratings, choices)
        path = self.path / "questionnaires" / f"{participant}_{task}_nasa-tlx.json"
        if path.exists():
            raise StudyError(f"{path} exists already: answers are never overwritten")
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps({"participant": participant, "task": task, **scores}, indent=1))
        os.replace(tmp, path)
        self.log("questionnaire_done", participant, step=step.key, file=str(path.relative_to(self.path)))
        return scores

    def record_success(self, participant: str, recording: str, posts: dict[str, bool]) -> None:
        """The coordinator's per-post success of a pick-and-place trial (one attempt per post)."""
        if not any(t.name == recording for t in self.trials(participant)):
            raise StudyError(f"{participant} has no trial {recording!r}")
        self.log("success_entered", participant, recording=recording, posts={k: bool(v) for k, v in posts.items()})

    def tlx_records(self) -> list[dict[str, Any]]:
        """Every NASA-TLX answered: participant, group, task, ratings, raw, weighted (and weights)."""
        out = []
        for f in sorted((self.path / "questionnaires").glob("*_nasa-tlx.json")):
            try:
                doc = json.loads(f.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue  # a questionnaire cut by a crash is not an answer
            pid = doc.get("participant")
            if pid in self.participants:
                out.append({**doc, "group": self.group(pid)})
        return out

    def set_demonstration(self, task: str, recording: str | os.PathLike[str]) -> Path:
        """The expert's demonstration of ``task`` that the AR trials play (logged; the latest one holds)."""
        from dvstear.recording.reader import read_recording

        if task not in {t["task"] for t in self.protocol.tasks}:
            raise StudyError(
                f"the protocol has no task {task!r} (its tasks: {[t['task'] for t in self.protocol.tasks]})"
            )
        path = Path(recording).resolve()
        rec = read_recording(path, warn=False)  # a recording that does not open is refused now, not mid-trial
        recorded = (rec.metadata.get("task") or {}).get("name")
        if recorded is not None and recorded != task:
            raise StudyError(f"{recording} is a recording of {recorded}, not of {task}")
        try:
            stored = str(path.relative_to(self.path.resolve()))
        except ValueError:
            stored = str(path)
        self.log("demonstration_set", "", task=task, recording=stored)
        return path

    def demonstration(self, task: str) -> Path | None:
        """The demonstration set for ``task`` (None when none was)."""
        found = None
        for e in self.events():
            if e["event"] == "demonstration_set" and e.get("task") == task:
                found = e["recording"]
        if found is None:
            return None
        p = Path(found)
        return p if p.is_absolute() else self.path / p

    def recording_path(self, participant: str, step: Step, attempt: int) -> Path:
        path = self.path / "trials" / step.trial_name(participant, attempt)
        if path.exists():
            raise StudyError(f"{path} exists already: a recording is never overwritten")
        return path
