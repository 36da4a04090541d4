"""``dvstear record``, ``dvstear info``, ``dvstear export csv``, ``dvstear repair``: task-frame recordings."""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from dvstear.calibration.correction_model import CORRECTION_MODELS
from dvstear.cli.common import UsageError, add_source_options, other_robot_option, print_json, source_config
from dvstear.errors import DvstearError
from dvstear.geometry.transforms import pq_xyzw_from_transform


def add_parsers(sub: argparse._SubParsersAction) -> None:
    rec = sub.add_parser("record", help="record a demonstration in the task frame (ROS 2 bag, MCAP)")
    add_source_options(rec)
    rec.add_argument("--task", default="wire-chaser", help="built-in task name or a task YAML file")
    rec.add_argument("--duration", type=float, default=5.0, help="seconds to record")
    rec.add_argument(
        "--out", type=Path, required=True, help="recording name, e.g. run1.mcap (a bag folder run1/ holding run1.mcap)"
    )
    rec.add_argument("--rig", type=Path, help="rig folder with the calibrations (see `dvstear calibrate`)")
    other_robot_option(rec)
    rec.add_argument(
        "--oracle",
        action="store_true",
        help="twin only, no rig: use the twin's true calibration (marked in the recording; no figure about "
        "calibration can come from it)",
    )
    rec.add_argument(
        "--correction", choices=CORRECTION_MODELS, help="the rig's API correction to use (default: the rig's choice)"
    )
    rec.add_argument("--video", action="store_true", help="also record the stereo video (JPEG, image_raw/compressed)")
    rec.add_argument(
        "--collision-port", help="serial port of the collision sensor (default with the twin: its emulated Arduino)"
    )
    rec.add_argument(
        "--segments-by", choices=("camera", "clutch"), help="a quick tap of this pedal marks start, half_way, end"
    )
    rec.add_argument("--stale-ms", type=float, default=100.0, help="a stream silent this long is recorded as a gap")
    rec.add_argument(
        "--pedal-control",
        choices=("camera", "clutch"),
        help="wait for a quick tap of this pedal to start; taps mark half_way and end; the end tap stops the recording",
    )
    rec.set_defaults(func=run_record)

    info = sub.add_parser("info", help="summarise a recording")
    info.add_argument("file", type=Path)
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=run_info)

    exp = sub.add_parser("export", help="export a recording")
    esub = exp.add_subparsers(dest="export_format", required=True, metavar="{csv}")
    c = esub.add_parser("csv", help="one CSV per stream (for MATLAB and pandas)")
    c.add_argument("file", type=Path)
    c.add_argument("--out", type=Path, help="output folder (default: <recording>_csv)")
    c.set_defaults(func=run_export_csv)

    rp = sub.add_parser(
        "repair",
        help="write the readable part of a damaged or truncated recording as a clean one, its losses recorded as gaps",
        description="Reads IN as `dvstear info` does (every complete, undamaged chunk; chunk CRCs checked) and "
        "writes every readable message to OUT, a new recording closed properly, with each damaged or missing "
        "span recorded on /dvstear/gaps and in its metadata (repaired_from). IN is never changed.",
    )
    rp.add_argument("input", type=Path, help="the damaged recording (bag folder or .mcap)")
    rp.add_argument("output", type=Path, help="the repaired recording to write (must not exist)")
    rp.set_defaults(func=run_repair)

    co = sub.add_parser(
        "consensus",
        help="the mean of several demonstrations of a task (DTW-aligned, averaged on SE(3)) as a recording",
        description="Aligns the recordings in time by dynamic time warping on the task-frame tool poses and jaws "
        "(their segment marks as anchors), averages them (positions, a proper rotation mean, jaws) and writes "
        "the mean as a normal recording at the inputs' rate, with its spread per sample on /PSMx/consensus_spread.",
    )
    co.add_argument("inputs", nargs="+", type=Path, help="two or more recordings of one task")
    co.add_argument("--out", type=Path, required=True, help="the consensus recording to write (must not exist)")
    co.add_argument("--psm", action="append", help="the PSMs to average (default: those every input has)")
    co.add_argument("--iterations", type=int, default=2, help="alignment passes (DTW barycentre averaging)")
    co.add_argument("--json", action="store_true")
    co.set_defaults(func=run_consensus)


def check_rig_or_oracle(args: argparse.Namespace, kind: str) -> bool:
    """True for the oracle (``--oracle`` on the twin); a clear error without a rig otherwise."""
    if args.rig and args.oracle:
        raise UsageError("--rig and --oracle exclude each other")
    if args.oracle and kind != "sim":
        raise UsageError("--oracle is the twin's truth: only with --source sim")
    if not args.rig and not args.oracle:
        hint = (
            "; on the twin, `dvstear calibrate twin --rig DIR` makes one, or --oracle uses the twin's true "
            "calibration (for demos: nothing measured that way says anything about calibration)"
            if kind == "sim"
            else ""
        )
        raise UsageError(f"--rig DIR is needed (the cameras, hand-eye and API correction of this robot){hint}")
    return bool(args.oracle)


def run_record(args: argparse.Namespace) -> int:
    from dvstear.backends import open_sources
    from dvstear.calibration.rig import Rig
    from dvstear.calibration.session import calibrate_session
    from dvstear.recording.session import RecordingSession

    if not args.duration > 0:
        raise UsageError("--duration must be positive")
    kind, cfg = source_config(args, task=args.task)
    oracle = check_rig_or_oracle(args, kind)
    sources = open_sources(kind, cfg)
    with sources:
        sources.require_video()  # a recording is registered from the video: a source without one says so now
        assert sources.task is not None
        if oracle:
            sys.stderr.write(
                "--oracle: the twin's true hand-eye and an ideal API correction (marked in the recording)\n"
            )
        session_cal = calibrate_session(
            sources, None if oracle else Rig(args.rig), model=args.correction, other_robot=args.other_robot
        )
        cal, T_right = session_cal.calibration, session_cal.c_T_ck_right
        session = RecordingSession(
            sources,
            cal,
            args.out,
            duration_s=args.duration,
            c_T_ck_right=T_right,
            pedal_control=args.pedal_control,
            segments_by=args.segments_by,
            stale_s=args.stale_ms / 1e3,
            collision_port=args.collision_port,
            record_video=args.video,
            on_event=_print_event,
            extra_metadata={"oracle_calibration": oracle},
        )
        from dvstear.signals import stop_on_signals

        def stop() -> None:
            session.stop_requested = True

        with stop_on_signals(stop) as interrupted:
            summary = session.run()
    for stream, t in summary.timing.items():
        print(
            f"  {stream:24s} {t['messages']:6d} messages, {t['missed']} missed, latency "
            f"{t['latency_ms_median']:.1f} ms median, {t['latency_ms_p99']:.1f} ms p99"
        )
    video_note = f", {summary.video_frames} stereo frames" if args.video else ""
    stopped = (
        f" (stopped by {interrupted.signal_name} after {(summary.end_ns - summary.start_ns) * 1e-9:.1f} s; "
        "the file is closed and complete up to there)"
        if interrupted.requested
        else ""
    )
    print(
        f"wrote {summary.mcap}: {', '.join(f'{k} {v}' for k, v in summary.samples.items())} samples"
        f"{video_note}, {len(summary.gaps)} gaps{stopped}",
        flush=True,
    )
    return 130 if interrupted.signal_name == "SIGINT" else 143 if interrupted.requested else 0


def _print_event(event) -> None:  # type: ignore[no-untyped-def]
    if event.kind in ("waiting", "progress", "segment"):
        print(event.message, flush=True)
    elif event.kind in ("sensor", "gap", "shortfall") and not event.data.get("connected", False):
        sys.stderr.write(event.message + "\n")


def _rate_hz(stamps: np.ndarray) -> float | None:
    """Messages per second over a stream, or None where that means nothing (events: pedal taps, a
    single message, everything within 50 ms)."""
    if len(stamps) < 3 or (stamps[-1] - stamps[0]) < 50_000_000:
        return None
    return float((len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9))


def _grouped_gaps(gaps: list[dict]) -> list[str]:
    """One line per gap, or per span and reason shared by several streams (damage hits them all)."""
    groups: dict[tuple, list[str]] = {}
    for g in gaps:
        groups.setdefault((g["start_ns"], g["end_ns"], g["reason"]), []).append(str(g["stream"]))
    lines = []
    for (start, end, reason), names in groups.items():
        who = names[0] if len(names) == 1 else f"{len(names)} streams"
        lines.append(f"{who}: {(end - start) * 1e-9:.3f} s, {reason}")
    return lines


def run_info(args: argparse.Namespace) -> int:
    from dvstear.recording.reader import read_recording

    rec = read_recording(args.file)
    streams = {}
    for topic, st in sorted(rec.stamps.items()):
        rate = _rate_hz(st)
        streams[topic] = {
            "messages": len(st),
            "start_ns": int(st[0]) if len(st) else None,
            "end_ns": int(st[-1]) if len(st) else None,
            "rate_hz": rate,
        }
    for topic, frames in sorted(rec.images.items()):
        st_img = [t for t, _ in frames]
        rate = _rate_hz(np.asarray(st_img, dtype=np.int64))
        streams[topic] = {
            "messages": len(st_img),
            "start_ns": st_img[0] if st_img else None,
            "end_ns": st_img[-1] if st_img else None,
            "rate_hz": rate,
        }
    doc = {
        "file": str(args.file),
        "truncated": rec.truncated,
        "damaged": rec.damaged,
        "task": rec.metadata.get("task", {}).get("name"),
        "setup": rec.metadata.get("setup"),
        "tools": rec.metadata.get("tools"),
        "software_version": rec.metadata.get("software_version"),
        "streams": streams,
        "gaps": rec.gaps,
        "segments": rec.segments,
    }
    if args.json:
        print_json(doc)
        return 0
    print(
        f"{args.file}: task {doc['task']}, setup {doc['setup']}, dvstear {doc['software_version']}"
        + (" (TRUNCATED: read up to the last complete chunk)" if rec.truncated else "")
    )
    for d in rec.damaged:
        where = f"{d['bytes']} bytes at offset {d['offset']}" if d["offset"] is not None else "single messages"
        print(f"  DAMAGED: {where}, {(d['end_ns'] - d['start_ns']) * 1e-9:.3f} s of data: {d['reason']}")
    for topic, s in streams.items():
        dur = ((s["end_ns"] or 0) - (s["start_ns"] or 0)) * 1e-9
        hz = f"{s['rate_hz']:6.1f} Hz" if s["rate_hz"] is not None else "  (events)"
        print(f"  {topic:28s} {s['messages']:7d} messages  {dur:7.2f} s  {hz}")
    print(f"  gaps: {len(rec.gaps)}" + "".join(f"\n    {line}" for line in _grouped_gaps(rec.gaps)))
    if rec.segments:
        print("  segments: " + ", ".join(f"{s['name']} @ {s['stamp_ns']}" for s in rec.segments))
    return 0


def run_repair(args: argparse.Namespace) -> int:
    from dvstear.recording.repair import repair_recording

    report = repair_recording(args.input, args.output)
    print(
        f"wrote {report['output']}: {report['messages']} messages of {report['streams']} streams kept, "
        f"{len(report['damaged'])} damaged part(s) recorded as gaps"
        + (", the input was truncated" if report["truncated"] else "")
    )
    return 0


def run_export_csv(args: argparse.Namespace) -> int:
    from dvstear.recording.reader import read_recording

    rec = read_recording(args.file)
    from dvstear.recording.session import bag_path

    out = args.out or Path(str(bag_path(args.file)) + "_csv")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for topic, stamps in sorted(rec.stamps.items()):
        name = topic.strip("/").replace("/", "_") + ".csv"
        with (out / name).open("w", newline="") as f:
            w = csv.writer(f)
            if topic in rec.poses:
                w.writerow(["stamp_ns", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"])
                t, q = pq_xyzw_from_transform(rec.poses[topic])
                for s, tt, qq in zip(stamps, np.atleast_2d(t), np.atleast_2d(q), strict=True):
                    w.writerow([int(s), *map(repr, tt.tolist()), *map(repr, qq.tolist())])
            elif topic in rec.joints:
                w.writerow(["stamp_ns", *rec.joint_names[topic]])
                for s, row in zip(stamps, rec.joints[topic], strict=True):
                    w.writerow([int(s), *map(repr, row.tolist())])
            elif topic in rec.values:
                w.writerow(["stamp_ns", "value"])
                for s, v in zip(stamps, rec.values[topic], strict=True):
                    w.writerow([int(s), int(v)])
            else:
                continue
        written.append(name)
    if rec.gaps:
        with (out / "gaps.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["stream", "start_ns", "end_ns", "reason"])
            for g in rec.gaps:
                w.writerow([g["stream"], g["start_ns"], g["end_ns"], g["reason"]])
        written.append("gaps.csv")
    if not any(n != "gaps.csv" for n in written):
        raise DvstearError(
            f"{args.file}: no stream holds any sample, nothing was exported"
            + (f" ({rec.loss()})" if rec.loss() else "")
        )
    print(
        f"wrote {len(written)} CSV files to {out}/ "
        "(columns: stamp_ns, then metres and quaternion xyzw, joint names, or value)"
    )
    return 0


def run_consensus(args: argparse.Namespace) -> int:
    import json

    from dvstear.playback.consensus import consensus, jerk_rms, write_consensus
    from dvstear.recording.reader import read_recording

    if len(args.inputs) < 2:
        raise UsageError("a consensus needs at least two recordings")
    if args.iterations < 1:
        raise UsageError("--iterations: 1 or more")
    recs = [read_recording(p) for p in args.inputs]
    say = (lambda _m: None) if args.json else (lambda m: print(m, flush=True))
    c = consensus(recs, psms=tuple(args.psm) if args.psm else None, iterations=args.iterations, progress=say)
    mcap = write_consensus(c, recs[0], args.out)
    doc = {
        "consensus": str(mcap),
        "inputs": [str(p) for p in args.inputs],
        "rate_hz": c.rate_hz,
        "duration_s": c.duration_s,
        "input_durations_s": c.durations_s,
        "segments": dict(c.segments),
        "jerk_rms": {
            p: {
                "consensus": jerk_rms(c.s_T_psm[p][:, :3, 3], c.rate_hz),
                "inputs": [jerk_rms(r.s_T_psm(p)[1][:, :3, 3], c.rate_hz) for r in recs],
            }
            for p in c.psms
        },
        "spread": {
            p: {
                "position_mm_mean": float(c.spread[p][:, 0].mean()),
                "rotation_deg_mean": float(c.spread[p][:, 1].mean()),
            }
            for p in c.psms
        },
    }
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    durations = ", ".join(f"{d:.1f}" for d in c.durations_s)
    print(f"wrote {mcap}: {c.duration_s:.1f} s at {c.rate_hz:.0f} Hz (inputs {durations} s)")
    for p in c.psms:
        jc = jerk_rms(c.s_T_psm[p][:, :3, 3], c.rate_hz)
        ji = ", ".join(f"{jerk_rms(r.s_T_psm(p)[1][:, :3, 3], c.rate_hz):.2f}" for r in recs)
        sp = c.spread[p]
        print(
            f"  {p}: jerk {jc:.2f} m/s^3 (inputs {ji}); spread {sp[:, 0].mean():.2f} mm, {sp[:, 1].mean():.2f} deg mean"
        )
    return 0
