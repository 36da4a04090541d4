"""The study's tables, from its folder: one row per recorded trial, and one row per participant.

* :func:`trial_rows`: every trial attempt the log knows, its status, and the metrics computed from
  its recording (:func:`dvstear.study.metrics.trial_metrics`), with the recording each row came
  from; a trial whose recording cannot be read says why in ``error`` and has no metrics;
* :func:`participant_rows`: per participant, the mean of each metric over the finished trials of a
  phase (the paper's: the evaluation trials), one column per task and metric, and the NASA-TLX
  scores per task: the input of ``dvstear study stats``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dvstear.study.folder import Study

__all__ = ["METRIC_COLUMNS", "participant_rows", "trial_rows", "write_csv", "write_parquet"]

#: the per-trial metric columns, in the table's order
METRIC_COLUMNS = (
    "duration_s",
    "collisions",
    "collision_time_s",
    "collision_mean_s",
    "collision_excluded_s",
    "hand_use_PSM1_s",
    "hand_use_PSM3_s",
    "hand_balance_s",
    "clutch_presses",
    "success_fraction",
)


def _follow_columns(follow: dict[str, Any]) -> dict[str, Any]:
    """Live follow scoring (AR trials only, the ghosts to follow): not compared between the groups."""
    out: dict[str, Any] = {}
    for p in ("PSM1", "PSM3"):
        f = follow.get(p)
        out[f"follow_mm_{p}"] = "" if f is None else f["error_mm"]["mean"]
        out[f"follow_lag_s_{p}"] = "" if f is None or f.get("lag_s") is None else f["lag_s"]
    return out


def _flatten(m: dict[str, Any]) -> dict[str, Any]:
    c = m.get("collisions") or {}
    use = m.get("hand_use_s") or {}
    return {
        "duration_s": m["duration_s"],
        "duration_source": m["duration_source"],
        "collisions": c.get("count", ""),
        "collision_time_s": c.get("total_s", ""),
        "collision_mean_s": c.get("mean_s", ""),
        "collision_excluded_s": c.get("excluded_s", ""),
        "hand_use_PSM1_s": use.get("PSM1", ""),
        "hand_use_PSM3_s": use.get("PSM3", ""),
        "hand_balance_s": "" if m.get("hand_balance_s") is None else m["hand_balance_s"],
        "clutch_presses": m["clutch_presses"],
        # AR trials only (the ghosts to follow): not compared between the groups
        **_follow_columns(m.get("follow") or {}),
        "notes": "; ".join(m.get("notes", [])),
    }


def trial_rows(
    study: Study, tasks: dict[str, Any] | None = None, progress: Callable[[int, int], None] | None = None
) -> list[dict[str, Any]]:
    """One row per trial attempt (module docstring). ``tasks``: task name -> TaskDefinition, for
    trials without marks (their duration from the task's region). ``progress(done, total)`` after
    each recording read (a study's 480 recordings take minutes)."""
    from dvstear.recording.reader import read_recording
    from dvstear.study.metrics import trial_metrics
    from dvstear.tasks.definition import load_task

    success: dict[str, dict[str, bool]] = {}
    for e in study.events():
        if e["event"] == "success_entered":
            success[e["recording"]] = e["posts"]
    rows = []
    cache = dict(tasks or {})
    everything = study.trials()
    for k, t in enumerate(everything):
        if progress is not None and k:
            progress(k, len(everything))
        task_name, phase, index = t.step.split("/")
        row: dict[str, Any] = {
            "participant": t.participant,
            "group": study.group(t.participant),
            "task": task_name,
            "phase": phase,
            "trial": int(index),
            "attempt": t.attempt,
            "status": t.status,
            "ar": t.ar,
            "recording": f"trials/{t.name}",
            "error": "",
        }
        posts = success.get(t.name)
        row["success_fraction"] = (sum(posts.values()) / len(posts)) if posts else ""
        path = study.path / "trials" / t.name
        if not path.exists() and (study.path / "trials" / f"{t.name}.mcap").exists():
            path = study.path / "trials" / f"{t.name}.mcap"
            row["recording"] = f"trials/{t.name}.mcap"
        try:
            rec = read_recording(path, warn=False)
            if task_name not in cache:
                try:
                    cache[task_name] = load_task(task_name)
                except Exception:  # a lab's task not installed: only trials with marks get a duration
                    cache[task_name] = None
            row.update(_flatten(trial_metrics(rec, cache[task_name])))
        except Exception as exc:  # one unreadable trial must not hide the others
            row["error"] = f"{type(exc).__name__}: {exc}"
        rows.append(row)
    # in the order of the participants and their schedules (not of the log, which concurrent
    # sessions interleave): the same study gives the same table
    order = {p: i for i, p in enumerate(study.participants)}
    steps = {p: {s.key: i for i, s in enumerate(study.schedule(p))} for p in study.participants}
    rows.sort(
        key=lambda r: (
            order.get(r["participant"], len(order)),
            steps.get(r["participant"], {}).get(f"{r['task']}/{r['phase']}/{r['trial']:02d}", 1 << 30),
            r["attempt"],
        )
    )
    return rows


def participant_rows(study: Study, rows: Sequence[dict[str, Any]], phase: str = "evaluation") -> list[dict[str, Any]]:
    """Per participant: the mean of each metric over the done trials of ``phase``, per task, and
    the NASA-TLX scores per task (module docstring)."""
    out = []
    for pid in study.participants:
        rec: dict[str, Any] = {"participant": pid, "group": study.group(pid)}
        for task in sorted({r["task"] for r in rows} | {t["task"] for t in study.protocol.tasks}):
            mine = [
                r
                for r in rows
                if r["participant"] == pid
                and r["task"] == task
                and r["phase"] == phase
                and r["status"] == "done"
                and not r["error"]
            ]
            for col in METRIC_COLUMNS:
                vals = [float(r[col]) for r in mine if r.get(col, "") != ""]
                rec[f"{task}_{col}"] = sum(vals) / len(vals) if vals else ""
            rec[f"{task}_trials"] = len(mine)
            tlx = study.path / "questionnaires" / f"{pid}_{task}_nasa-tlx.json"
            if tlx.is_file():
                doc = json.loads(tlx.read_text())
                rec[f"{task}_tlx_raw"] = doc.get("raw", "")
                rec[f"{task}_tlx_weighted"] = "" if doc.get("weighted") is None else doc["weighted"]
            else:
                rec[f"{task}_tlx_raw"] = rec[f"{task}_tlx_weighted"] = ""
        out.append(rec)
    return out


def write_csv(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with p.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) and math.isfinite(v) else v) for k, v in r.items()})
    return p


def write_parquet(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """The same rows as :func:`write_csv`, typed (numbers as numbers, an empty cell as null)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    columns = list(dict.fromkeys(k for r in rows for k in r))
    data = {c: [None if r.get(c, "") == "" else r.get(c) for r in rows] for c in columns}
    pq.write_table(pa.table(data), p)
    return p
