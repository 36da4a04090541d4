"""A trial's metrics, computed from its recording (never typed in): the paper's user-study measures.

* **duration**: from the ``start`` mark to the ``end`` mark (the pedal taps, ``/dvstear/segments``);
  where a mark is missing, from the first moment a tool enters the task's region to the last moment
  one leaves it (:func:`task_region`: the task's bounding box, 2 cm around it and 6 cm above), and
  said so (``duration_source``);
* **collisions** (the wire-chaser's sensor, ``/collision``): contacts are the runs of closed
  samples; two contacts less than ``debounce_s`` apart are one (a ring sliding along the wire
  chatters on the contact), then the count, the total time in contact and the mean duration of a
  contact. Time inside a gap of the sensor's stream (unplugged, silent; and any silence over 0.1 s
  between its 100 Hz samples the recording did not mark) is excluded and reported: a contact is
  never invented or lost silently across it;
* **hand use**: a hand is in use while its tool moves faster than ``moving_mps`` (3 mm/s) in the
  task frame, the position smoothed over ``window_s`` (0.5 s). The speed and not the arm's
  engagement, because on a dVRK both arms are engaged for the whole trial whether the hand works or
  rests. The reported kinematics move more than the tool does (on the twin under the realistic
  profile, a novice's working PSM1, truly 40 s over 3 mm/s in a 71 s run, reports 54 s: its
  joints' backlash jumps by the dead band at each reversal in the reported kinematics, not in the
  tool), so the threshold sits above the resting arm's reported motion. A measure to read as a
  comparison between participants on the same robot, not as absolute seconds;
* **clutch presses**: the presses (rising edges) of ``/console/clutch`` within the trial.

Pure functions of a :class:`~dvstear.recording.reader.Recording`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvstear.recording.reader import Recording
from dvstear.tasks.definition import TaskDefinition

__all__ = ["contacts", "task_region", "trial_metrics"]

Array = NDArray[np.float64]


def task_region(task: TaskDefinition, margin_m: float = 0.02, above_m: float = 0.06) -> tuple[Array, Array]:
    """Where the tools work on the task (task frame): the bounding box of its markers, fiducials and
    wire, ``margin_m`` around it and ``above_m`` above its highest point (the instruments work over
    the task, their control point a centimetre or more behind the jaw tips)."""
    pts = [task.marker_corners_s()] if task.markers else []
    pts += [np.asarray(list(task.fiducials.values()), dtype=np.float64).reshape(-1, 3)] if task.fiducials else []
    if task.wire_chaser is not None:
        pts.append(np.asarray(task.wire_chaser.wire_points_s, dtype=np.float64))
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0) - margin_m, allp.max(axis=0) + margin_m
    hi[2] = allp[:, 2].max() + above_m
    return lo, hi


def _intervals(stamps: NDArray[np.int64], closed: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Runs of closed samples as [first, last] stamp intervals."""
    out = []
    start = None
    for t, c in zip(stamps.tolist(), closed.tolist(), strict=True):
        if c and start is None:
            start = t
            last = t
        elif c:
            last = t
        elif start is not None:
            out.append((start, t))  # open again at t: the contact lasted until then
            start = None
    if start is not None:
        out.append((start, last))
    return out


def contacts(
    stamps: NDArray[np.int64],
    closed: NDArray[np.bool_],
    t0: int,
    t1: int,
    gaps: Sequence[tuple[int, int]] = (),
    debounce_s: float = 0.05,
) -> dict[str, Any]:
    """Contact segments of a sensor stream within [t0, t1], gaps excluded (module docstring)."""
    sel = (stamps >= t0) & (stamps <= t1)
    runs = _intervals(stamps[sel], closed[sel])
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and (a - merged[-1][1]) < debounce_s * 1e9:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    # cut the contacts by the gaps: what the sensor did not report is neither contact nor free
    kept: list[tuple[int, int]] = []
    for a, b in merged:
        pieces = [(a, b)]
        for g0, g1 in gaps:
            nxt = []
            for x, y in pieces:
                if y <= g0 or x >= g1:
                    nxt.append((x, y))
                    continue
                if x < g0:
                    nxt.append((x, g0))
                if y > g1:
                    nxt.append((g1, y))
            pieces = nxt
        kept += pieces
    excluded = sum(max(0, min(g1, t1) - max(g0, t0)) for g0, g1 in gaps) * 1e-9
    total = sum(b - a for a, b in kept) * 1e-9
    n = len(kept)
    return {
        "count": n,
        "total_s": total,
        "mean_s": total / n if n else 0.0,
        "excluded_s": excluded,
        "gaps": len([g for g in gaps if g[1] > t0 and g[0] < t1]),
        "segments": [[(a - t0) * 1e-9, (b - t0) * 1e-9] for a, b in kept],
        "excluded": [[(max(g0, t0) - t0) * 1e-9, (min(g1, t1) - t0) * 1e-9] for g0, g1 in gaps if g1 > t0 and g0 < t1],
    }


def _merge(spans: list[tuple[int, int]]) -> list[tuple[int, int]]:
    out: list[list[int]] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def _speed(stamps: NDArray[np.int64], poses: Array, window_s: float = 0.2) -> Array:
    """Tip speed (m/s) at each sample, the position smoothed over ``window_s``."""
    if len(stamps) < 3:
        return np.zeros(len(stamps))
    t = (stamps - stamps[0]) * 1e-9
    p = poses[:, :3, 3]
    dt = float(np.median(np.diff(t)))
    k = max(1, round(window_s / max(dt, 1e-6)))
    kernel = np.ones(k) / k
    smooth = np.stack([np.convolve(p[:, i], kernel, mode="same") for i in range(3)], axis=1)
    v = np.gradient(smooth, t, axis=0)
    return np.linalg.norm(v, axis=1)


def trial_metrics(
    rec: Recording,
    task: TaskDefinition | None = None,
    moving_mps: float = 0.003,
    window_s: float = 0.5,
    debounce_s: float = 0.05,
) -> dict[str, Any]:
    """The metrics of one trial (module docstring), with the recording they came from."""
    marks = {s.get("name"): int(s.get("stamp_ns", 0)) for s in rec.segments if "stamp_ns" in s}
    psms = sorted({t.split("/")[1] for t in rec.poses if t.endswith("/task_cp")})
    out: dict[str, Any] = {"recording": str(rec.path), "psms": psms, "notes": []}
    if "start" in marks and "end" in marks and marks["end"] > marks["start"]:
        t0, t1 = marks["start"], marks["end"]
        out["duration_source"] = "marks"
    else:
        if task is None:
            raise ValueError(f"{rec.path}: no start and end marks, and no task to find the tools' region in")
        lo, hi = task_region(task)
        inside_t = []
        for psm in psms:
            st, poses = rec.s_T_psm(psm)
            p = poses[:, :3, 3]
            inside = np.all((p >= lo) & (p <= hi), axis=1)
            if inside.any():
                inside_t += [int(st[inside][0]), int(st[inside][-1])]
        if not inside_t:
            raise ValueError(f"{rec.path}: no marks and no tool ever in the task's region: no duration")
        t0, t1 = min(inside_t), max(inside_t)
        out["duration_source"] = "task_region"
        out["notes"].append(
            "no start/end marks: the duration runs from a tool entering the task's region to leaving it"
        )
    out["start_ns"], out["end_ns"] = t0, t1
    out["duration_s"] = (t1 - t0) * 1e-9
    if "/collision" in rec.values:
        st = rec.stamps["/collision"]
        # the recording's gaps of the sensor, and any silence longer than 0.1 s it did not mark
        gaps = [
            (int(g["start_ns"]), int(g["end_ns"])) for g in rec.gaps if g.get("stream") in ("collision", "/collision")
        ]
        holes = np.flatnonzero(np.diff(st) > 100_000_000)
        gaps += [(int(st[k]), int(st[k + 1])) for k in holes]
        if len(st) and st[0] > t0 + 100_000_000:
            gaps.append((t0, int(st[0])))
        if len(st) and st[-1] < t1 - 100_000_000:
            gaps.append((int(st[-1]), t1))
        out["collisions"] = contacts(st, rec.values["/collision"] > 0.5, t0, t1, _merge(gaps), debounce_s)
    else:
        out["collisions"] = None
        out["notes"].append("no /collision in the recording (no sensor, or not a wire chaser)")
    use = {}
    for psm in psms:
        st, poses = rec.s_T_psm(psm)
        v = _speed(st, poses, window_s)
        sel = (st >= t0) & (st <= t1)
        if sel.sum() < 2:
            use[psm] = 0.0
            continue
        ts = st[sel]
        dt = np.diff(ts, append=ts[-1]) * 1e-9
        use[psm] = float(dt[v[sel] > moving_mps].sum())
    out["hand_use_s"] = use
    out["hand_balance_s"] = abs(use.get("PSM1", 0.0) - use.get("PSM3", 0.0)) if len(psms) >= 2 else None
    out["hand_use_threshold_mps"] = moving_mps
    out["hand_use_window_s"] = window_s
    # live follow scoring (AR trials): the playback's score of this trial, written into its recording
    out["follow"] = rec.metadata.get("follow_score") or None
    if "/console/clutch" in rec.values:
        cst, down = rec.stamps["/console/clutch"], rec.values["/console/clutch"] > 0.5
        press = down & ~np.r_[False, down[:-1]]
        out["clutch_presses"] = int((press & (cst >= t0) & (cst <= t1)).sum())
    else:
        out["clutch_presses"] = 0
        out["notes"].append("no /console/clutch in the recording: no presses counted")
    return out
