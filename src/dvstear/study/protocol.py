"""The study's protocol, its participants and each participant's schedule.

A protocol file (YAML) names the groups and, per task, its phases in order::

    name: dv-stear user study
    groups: [AR, NoAR]
    familiarisation: {task: peg-transfer, sessions: 6}
    tasks:
      - task: wire-chaser
        phases:
          - {name: practice, trials: 5, ar: [AR]}     # the groups that see the expert's ghosts
          - {name: break, minutes: 5}
          - {name: evaluation, trials: 5, ar: []}
          - {name: nasa-tlx}                          # the questionnaire, at the end of the task
      - task: pick-and-place
        phases: ...

:data:`PAPER_PROTOCOL` is the paper's (section "User study"). Which trials show AR follows from
the participant's group and the phase, never from memory: :func:`schedule` lists every step of
a participant's session in order.

Assignment (:func:`assign_groups`): balanced and reproducible. Participants are shuffled with the
study's seed and dealt to the groups in turn, so group sizes differ by at most one; with a
stratification field (handedness), the dealing runs within each stratum in turn, continuing the
rotation across strata, so that each stratum is balanced too as far as its size allows.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dvstear.errors import DvstearError

__all__ = [
    "PAPER_PROTOCOL",
    "Protocol",
    "ProtocolError",
    "Step",
    "assign_groups",
    "protocol_from_dict",
    "schedule",
]


class ProtocolError(DvstearError):
    """A protocol file that does not say what a session is."""


PAPER_PROTOCOL: dict[str, Any] = {
    "name": "dv-stear user study (the paper's protocol)",
    "groups": ["AR", "NoAR"],
    "familiarisation": {"task": "peg-transfer", "sessions": 6},
    "tasks": [
        {
            "task": task,
            "phases": [
                {"name": "practice", "trials": 5, "ar": ["AR"]},
                {"name": "break", "minutes": 5},
                {"name": "evaluation", "trials": 5, "ar": []},
                {"name": "nasa-tlx"},
            ],
        }
        for task in ("wire-chaser", "pick-and-place")
    ],
}


@dataclass(frozen=True)
class Step:
    """One step of a participant's session: a ``trial``, a ``break`` or a ``questionnaire``."""

    kind: str
    task: str
    phase: str
    index: int = 0  # the trial's number in its phase, from 1
    ar: bool = False
    minutes: float = 0.0

    @property
    def key(self) -> str:
        """Unique within a session: ``wire-chaser/practice/03``, ``wire-chaser/break``."""
        return f"{self.task}/{self.phase}/{self.index:02d}" if self.kind == "trial" else f"{self.task}/{self.phase}"

    def trial_name(self, participant: str, attempt: int = 1) -> str:
        """The recording's name: participant, task, phase and trial (a repeat gets ``_r2``, ...)."""
        base = f"{participant}_{self.task}_{self.phase}_{self.index:02d}"
        return base if attempt <= 1 else f"{base}_r{attempt}"


@dataclass(frozen=True)
class Protocol:
    name: str
    groups: tuple[str, ...]
    tasks: tuple[dict[str, Any], ...]
    familiarisation: dict[str, Any]
    raw: dict[str, Any]


def _err(where: str, msg: str) -> ProtocolError:
    return ProtocolError(f"protocol {where}: {msg}")


def protocol_from_dict(data: Any, source: str = "<protocol>") -> Protocol:
    if not isinstance(data, Mapping):
        raise _err(source, "must be a mapping with name, groups and tasks")
    groups = data.get("groups")
    if not isinstance(groups, Sequence) or len(groups) != 2 or len(set(map(str, groups))) != 2:
        raise _err(source, f"groups: two distinct names, got {groups!r}")
    tasks = data.get("tasks")
    if not isinstance(tasks, Sequence) or not tasks:
        raise _err(source, "tasks: a non-empty list")
    for i, t in enumerate(tasks):
        where = f"{source}: tasks[{i}]"
        if not isinstance(t, Mapping) or not isinstance(t.get("task"), str):
            raise _err(where, "each task needs a task name")
        phases = t.get("phases")
        if not isinstance(phases, Sequence) or not phases:
            raise _err(where, "phases: a non-empty list")
        names = set()
        for j, ph in enumerate(phases):
            w = f"{where}.phases[{j}]"
            if not isinstance(ph, Mapping) or not isinstance(ph.get("name"), str):
                raise _err(w, "each phase needs a name")
            if ph["name"] in names:
                raise _err(w, f"phase {ph['name']!r} twice in task {t['task']}")
            names.add(ph["name"])
            if "trials" in ph:
                if not isinstance(ph["trials"], int) or ph["trials"] < 1:
                    raise _err(w, f"trials: a positive integer, got {ph['trials']!r}")
                ar = ph.get("ar", [])
                if not isinstance(ar, Sequence) or isinstance(ar, str) or any(g not in groups for g in ar):
                    raise _err(w, f"ar: a list of the protocol's groups {list(groups)}, got {ar!r}")
            elif "minutes" in ph:
                if not isinstance(ph["minutes"], (int, float)) or ph["minutes"] <= 0:
                    raise _err(w, f"minutes: a positive number, got {ph['minutes']!r}")
            elif ph["name"] != "nasa-tlx":
                raise _err(
                    w, f"phase {ph['name']!r}: give trials (a recorded phase), minutes (a break) or name nasa-tlx"
                )
    fam = data.get("familiarisation") or {}
    if not isinstance(fam, Mapping):
        raise _err(source, "familiarisation: a mapping (task, sessions)")
    return Protocol(
        str(data.get("name", "study")),
        tuple(str(g) for g in groups),
        tuple(dict(t) for t in tasks),
        dict(fam),
        copy.deepcopy(dict(data)),
    )


def schedule(protocol: Protocol, group: str) -> list[Step]:
    """Every step of a session of a participant in ``group``, in order."""
    if group not in protocol.groups:
        raise ProtocolError(f"no group {group!r} in the protocol (its groups: {list(protocol.groups)})")
    steps: list[Step] = []
    for t in protocol.tasks:
        for ph in t["phases"]:
            if "trials" in ph:
                ar = group in ph.get("ar", [])
                steps += [Step("trial", t["task"], ph["name"], k, ar) for k in range(1, ph["trials"] + 1)]
            elif "minutes" in ph:
                steps.append(Step("break", t["task"], ph["name"], minutes=float(ph["minutes"])))
            else:
                steps.append(Step("questionnaire", t["task"], ph["name"]))
    return steps


def assign_groups(
    participants: Sequence[str],
    groups: Sequence[str],
    seed: int,
    strata: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """Balanced, seeded assignment of ``participants`` to ``groups`` (module docstring)."""
    if len(set(participants)) != len(participants):
        raise ProtocolError("participant ids must be unique")
    rng = np.random.default_rng(seed)
    order = list(participants)
    rng.shuffle(order)
    if strata:
        missing = [p for p in participants if p not in strata]
        if missing:
            raise ProtocolError(f"no stratum (e.g. handedness) for {missing}")
        keys = sorted({strata[p] for p in participants})
        order = [p for k in keys for p in order if strata[p] == k]
    # the rotation starts at a random group, so that an odd total does not always favour the first
    start = int(rng.integers(len(groups)))
    return {p: groups[(start + i) % len(groups)] for i, p in enumerate(order)}
