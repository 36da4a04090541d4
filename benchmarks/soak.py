"""Soak: a long realtime recording and a long looped playback on the twin, memory and CPU sampled.

Run: .venv/bin/python benchmarks/soak.py --minutes 60 [--only record|play] [--out DIR] [--every 60]

``record``: ``dvstear record --source sim --realtime`` for the whole time (three arms at 100 Hz, the
collision sensor on its pseudo-terminal); afterwards the recording is read back and every arm's
samples are counted against the 100 Hz the twin publishes (missed = expected - recorded), with the
recording's gaps. ``play``: ``dvstear play --loop --realtime`` of a 20 s expert recording over the
twin's live video for the whole time. Both run as child processes; their resident memory and CPU
time are read from ``/proc`` every ``--every`` seconds. Memory growth is the RSS at the end against
the RSS after the first ``--warmup`` seconds (caches filled), and as a least-squares slope per hour
over the samples after warm-up, both in % of the warm RSS. Prints one line per figure and writes
``DIR/soak.json``. Linux only (``/proc``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

TICK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")


def _tree(pid: int) -> list[int]:
    """The process and its descendants (the twin's helpers are threads; ROS is not involved)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            children = Path(f"/proc/{p}/task/{p}/children").read_text().split()
        except OSError:
            children = []
        todo += [int(c) for c in children]
    return out


def _sample(pid: int) -> tuple[float, float] | None:
    """(RSS MiB, CPU s) of the process tree, or None once it has gone."""
    rss = cpu = 0.0
    alive = False
    for p in _tree(pid):
        try:
            stat = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            statm = Path(f"/proc/{p}/statm").read_text().split()
        except OSError:
            continue
        alive = True
        cpu += (int(stat[11]) + int(stat[12])) / TICK  # utime, stime
        rss += int(statm[1]) * PAGE / 2**20
    return (rss, cpu) if alive else None


def _watch(cmd: list[str], seconds: float, every: float, label: str) -> tuple[list[dict], int, str]:
    print(f"{label}: {' '.join(cmd)}", flush=True)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.monotonic()
    samples: list[dict] = []
    tail: list[str] = []
    os.set_blocking(proc.stdout.fileno(), False)  # type: ignore[union-attr]
    next_t = t0
    while proc.poll() is None:
        now = time.monotonic()
        if now >= next_t:
            got = _sample(proc.pid)
            if got is not None:
                samples.append({"t_s": now - t0, "rss_mib": got[0], "cpu_s": got[1]})
                print(f"  {label} {now - t0:7.0f} s  RSS {got[0]:7.1f} MiB  CPU {got[1]:8.1f} s", flush=True)
            next_t += every
        try:
            chunk = proc.stdout.read()  # type: ignore[union-attr]
        except (OSError, TypeError):
            chunk = None
        if chunk:
            tail = (tail + chunk.splitlines())[-20:]
        if now - t0 > seconds + 600:
            proc.kill()
            break
        time.sleep(0.5)
    try:
        rest = proc.stdout.read() if proc.stdout else ""  # type: ignore[union-attr]
    except (OSError, TypeError):  # non-blocking and empty
        rest = ""
    if rest:
        tail = (tail + rest.splitlines())[-20:]
    return samples, proc.wait(), "\n".join(tail)


def _growth(samples: list[dict], warmup_s: float) -> dict[str, float | None]:
    warm = [s for s in samples if s["t_s"] >= warmup_s]
    if len(warm) < 2:
        return {"warm_rss_mib": None, "end_rss_mib": None, "growth_pct": None, "slope_pct_per_hour": None}
    t = np.array([s["t_s"] for s in warm])
    r = np.array([s["rss_mib"] for s in warm])
    slope = float(np.polyfit(t, r, 1)[0]) * 3600.0
    cpu = np.array([s["cpu_s"] for s in samples])
    wall = np.array([s["t_s"] for s in samples])
    return {
        "warm_rss_mib": float(r[0]),
        "end_rss_mib": float(r[-1]),
        "max_rss_mib": float(r.max()),
        "growth_pct": float(100.0 * (r[-1] - r[0]) / r[0]),
        "slope_pct_per_hour": float(100.0 * slope / r[0]),
        "cpu_percent": float(100.0 * (cpu[-1] - cpu[0]) / max(wall[-1] - wall[0], 1e-9)),
    }


def soak_record(out: Path, seconds: float, every: float, warmup_s: float) -> dict:
    from dvstear.recording.reader import read_recording

    bag = out / "soak_record"
    cmd = [sys.executable, "-m", "dvstear.cli.main", "record", "--source", "sim", "--oracle", "--task", "wire-chaser"]
    cmd += ["--realtime", "--resolution", "320x180", "--duration", f"{seconds:g}", "--out", str(bag)]
    samples, rc, tail = _watch(cmd, seconds, every, "record")
    doc: dict = {"command": " ".join(cmd[2:]), "exit": rc, "samples": samples, "memory": _growth(samples, warmup_s)}
    if rc != 0:
        doc["output"] = tail
        return doc
    rec = read_recording(bag)
    start = int(rec.metadata["start_ns"])
    ends = [int(s["stamp_ns"]) for s in rec.segments if s.get("name") == "end"]
    end = ends[-1] if ends else max(int(st[-1]) for st in rec.stamps.values() if len(st))
    # the twin publishes every 10 ms on its epoch's grid: the ticks from the start to the end mark
    expected = int((end - start) // 10_000_000) + 1
    arms = {}
    for arm in ("ECM", "PSM1", "PSM3"):
        topic = "/ECM/measured_cp" if arm == "ECM" else f"/{arm}/task_cp"
        got = len(rec.stamps.get(topic, []))
        arms[arm] = {"recorded": got, "expected": expected, "missed": max(0, expected - got)}
    doc.update(
        {
            "recorded_s": (end - start) * 1e-9,
            "arms": arms,
            "collision": len(rec.stamps.get("/collision", [])),
            "gaps": rec.gaps,
            "damaged": rec.damaged,
            "truncated": rec.truncated,
        }
    )
    return doc


def soak_play(out: Path, seconds: float, every: float, warmup_s: float) -> dict:
    expert = out / "soak_expert"
    if not expert.exists():
        subprocess.run(
            [sys.executable, "-m", "dvstear.cli.main", "record", "--source", "sim", "--oracle", "--duration", "20"]
            + ["--resolution", "320x180", "--out", str(expert)],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    cmd = [sys.executable, "-m", "dvstear.cli.main", "play", str(expert), "--source", "sim", "--oracle", "--loop"]
    cmd += ["--realtime", "--resolution", "320x180", "--fps", "10", "--duration", f"{seconds:g}", "--json"]
    samples, rc, tail = _watch(cmd, seconds, every, "play")
    doc: dict = {"command": " ".join(cmd[2:]), "exit": rc, "samples": samples, "memory": _growth(samples, warmup_s)}
    try:
        start = tail.index("{")
        played = json.loads(tail[start:])
        doc["playback"] = played.get("playback")
    except (ValueError, json.JSONDecodeError):
        doc["output"] = tail
    return doc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--only", choices=("record", "play"))
    ap.add_argument("--every", type=float, default=60.0, help="seconds between memory/CPU samples")
    ap.add_argument("--warmup", type=float, default=60.0, help="seconds before the reference RSS")
    ap.add_argument("--out", type=Path, default=Path("out/soak"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    seconds = args.minutes * 60.0
    warmup = min(args.warmup, seconds / 4)
    doc: dict = {"machine": f"{platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores"}
    doc["minutes"] = args.minutes
    if args.only in (None, "record"):
        doc["record"] = soak_record(args.out, seconds, args.every, warmup)
        r = doc["record"]
        m = r["memory"]
        print(f"record: exit {r['exit']}, {r.get('recorded_s', 0):.0f} s recorded", flush=True)
        for arm, a in r.get("arms", {}).items():
            print(f"  {arm}: {a['recorded']} of {a['expected']} samples, {a['missed']} missed")
        print(f"  gaps {len(r.get('gaps', []))}, collision samples {r.get('collision')}")
        print(
            f"  memory: {m['warm_rss_mib']} MiB after warm-up, {m['end_rss_mib']} MiB at the end: "
            f"{m['growth_pct']} % ({m['slope_pct_per_hour']} %/h by the slope), CPU {m.get('cpu_percent')} %"
        )
    if args.only in (None, "play"):
        doc["play"] = soak_play(args.out, seconds, args.every, warmup)
        p = doc["play"]
        m = p["memory"]
        print(f"play: exit {p['exit']}, {p.get('playback')}", flush=True)
        print(
            f"  memory: {m['warm_rss_mib']} MiB after warm-up, {m['end_rss_mib']} MiB at the end: "
            f"{m['growth_pct']} % ({m['slope_pct_per_hour']} %/h by the slope), CPU {m.get('cpu_percent')} %"
        )
    (args.out / "soak.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
