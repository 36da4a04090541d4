"""``dvstear record``, ``dvstear info``, ``dvstear export csv``: task-frame recordings."""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from dvstear.cli.common import UsageError, print_json
from dvstear.geometry.transforms import pq_xyzw_from_transform


def add_parsers(sub: argparse._SubParsersAction) -> None:
    rec = sub.add_parser("record", help="record a demonstration in the task frame (ROS 2 bag, MCAP)")
    add_source_options(rec)
    rec.add_argument("--task", default="wire-chaser", help="built-in task name or a task YAML file")
    rec.add_argument("--psm", action="append", help="ROS: a PSM to record (repeatable; default PSM1 and PSM3)")
    rec.add_argument("--tool", default="LARGE_NEEDLE_DRIVER:420006[1]", help="ROS: the instruments' tool key")
    rec.add_argument("--setup-name", default="lab", help="ROS: a name for this cart setup, kept in the recording")
    rec.add_argument("--setup", default="A", help="twin setup (sim)")
    rec.add_argument("--seed", type=int, default=0)
    rec.add_argument("--duration", type=float, default=5.0, help="seconds to record")
    rec.add_argument(
        "--out", type=Path, required=True, help="recording name, e.g. run1.mcap (a bag folder run1/ holding run1.mcap)"
    )
    rec.add_argument("--rig", type=Path, help="rig folder with the calibrations (see `dvstear calibrate`)")
    rec.add_argument("--realtime", action="store_true", help="run the twin on the live clock (like a robot)")
    rec.add_argument("--resolution", default="960x540", help="twin video resolution used for the registration")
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


def _bag_path(out: Path) -> Path:
    return out.with_suffix("") if out.suffix == ".mcap" else out


def open_sources(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """(robot, video, task, psms, tools, setup name, twin or None) for ``--source`` (sim or ros1)."""
    from dvstear.sim.endoscope import EndoscopeConfig, parse_resolution

    if args.source == "ros1":
        from dvstear.sources.ros1 import Ros1RobotSource, Ros1VideoSource
        from dvstear.tasks.definition import load_task

        if not args.rig:
            raise UsageError("--source ros1 needs --rig (the cameras, hand-eye and API correction of this robot)")
        psms = tuple(args.psm or ("PSM1", "PSM3"))
        robot = Ros1RobotSource(psms=psms, ecm=args.ecm_name)
        video = Ros1VideoSource(rig=args.rig_name, compressed=args.compressed)
        tools = dict.fromkeys(psms, args.tool)
        return robot, video, load_task(args.task), psms, tools, args.setup_name, None
    from dvstear.sim import DVRKTwin, SimRobotSource, SimVideoSource
    from dvstear.sources.base import ManualClock, MonotonicClock

    w, h = parse_resolution(args.resolution)
    twin = DVRKTwin(task=args.task, setup=args.setup, seed=args.seed, endoscope=EndoscopeConfig(width=w, height=h))
    clock = MonotonicClock() if args.realtime else ManualClock(twin.epoch_ns)
    tools = {p: twin.cart.psm(p).tool.key for p in twin.psm_names}
    robot, video = SimRobotSource(twin, clock=clock), SimVideoSource(twin, clock=clock)
    return robot, video, twin.task, twin.psm_names, tools, twin.setup.name, twin


def add_source_options(p: argparse.ArgumentParser) -> None:
    """``--source`` and the ROS options shared by every command that reads a robot or video."""
    p.add_argument("--source", choices=("sim", "ros1", "ros2"), default="sim", help="robot and video source")
    p.add_argument("--rig-name", default="jhu_daVinci", help="ROS: stereo rig name in /<rig>/left/image_raw")
    p.add_argument("--ecm-name", default="ECM", help="ROS: the ECM's arm name")
    p.add_argument("--compressed", action="store_true", help="ROS: subscribe to image_raw/compressed")


def run_record(args: argparse.Namespace) -> int:
    from dvstear.calibration.rig import Rig
    from dvstear.recording.recorder import Recorder, recording_metadata
    from dvstear.recording.session import oracle_calibration, session_calibration
    from dvstear.recording.writer import RecordingWriter

    if args.duration <= 0:
        raise UsageError("--duration must be positive")
    if args.source == "ros2":
        from dvstear.sources.ros2 import require_rclpy

        require_rclpy()
    robot, video, task, psms, tools, setup_name, twin = open_sources(args)
    bag = _bag_path(args.out)
    with robot, video:
        if args.rig:
            cal, T_right = session_calibration(Rig(args.rig), robot, video, task, psms)
        else:
            sys.stderr.write("no --rig: using the twin's true hand-eye and an ideal API correction (demo only)\n")
            cal, T_right = oracle_calibration(twin, robot, video, psms), None
        start = robot.clock.now_ns()
        if args.pedal_control:
            from dvstear.sources.base import ButtonEvent

            print(f"waiting for a quick tap of the {args.pedal_control} pedal to start recording", flush=True)
            wait_end = start + int(args.duration * 1e9)
            while robot.clock.now_ns() < wait_end:
                taps = [
                    m
                    for m in robot.read(timeout_s=0.05)
                    if isinstance(m, ButtonEvent) and m.button == args.pedal_control and m.state == 2
                ]
                if taps:
                    start = taps[0].stamp_ns
                    break
            else:
                raise UsageError(f"no tap of the {args.pedal_control} pedal within --duration; nothing recorded")
        meta = recording_metadata(cal, task.raw, tools, setup_name, start, T_right)
        writer = RecordingWriter(bag, psms, meta)
        emitter = sensor = None
        if twin is not None and twin.task.wire_chaser is not None:
            # the twin's circuit on a pseudo-terminal, read by the same code as a real Arduino
            from dvstear.recording.collision_sensor import CollisionSensor
            from dvstear.sim.collision import SerialCollisionEmitter

            emitter = SerialCollisionEmitter(lambda: twin.in_contact(robot.clock.now_ns())).start()
            sensor = CollisionSensor(args.collision_port or emitter.port, now_ns=robot.clock.now_ns).start()
        elif args.collision_port:
            from dvstear.recording.collision_sensor import CollisionSensor

            sensor = CollisionSensor(args.collision_port, now_ns=robot.clock.now_ns).start()
        if sensor is not None:
            import time

            deadline = time.monotonic() + 3.0
            while not sensor.connected and time.monotonic() < deadline:
                time.sleep(0.02)
            if not sensor.connected:
                sys.stderr.write("the collision sensor is not answering; recording without it (a gap is recorded)\n")
        button = args.pedal_control or args.segments_by
        recorder = Recorder(
            robot,
            writer,
            cal,
            task.name,
            psms,
            stale_s=args.stale_ms / 1e3,
            collision=sensor,
            segment_button=button,
        )
        if args.pedal_control:
            recorder.mark_segment("start", start)  # the tap that started the recording
            recorder.segments_marked = 1
        elif args.segments_by is None:
            recorder.mark_segment("start", start)
        end = start + int(args.duration * 1e9)
        last_report = start
        try:
            while robot.clock.now_ns() < end:
                recorder.step(timeout_s=0.05)
                if args.pedal_control and recorder.segments_marked >= len(recorder.segment_names):
                    break  # the end tap
                now = robot.clock.now_ns()
                if now - last_report >= 1_000_000_000:
                    last_report = now
                    print(f"recorded up to {now} ns ({(now - start) * 1e-9:.1f} s)", flush=True)
        finally:
            if args.segments_by is None and args.pedal_control is None:
                recorder.mark_segment("end", robot.clock.now_ns())
            timing = robot.timing() if hasattr(robot, "timing") else None
            if timing:
                writer.write_json("/dvstear/timing", robot.clock.now_ns(), timing)
            recorder.close()
            if sensor is not None:
                sensor.stop()
            if emitter is not None:
                emitter.stop()
    n = recorder.stats.samples
    for stream, t in (timing or {}).items():
        print(
            f"  {stream:24s} {t['messages']:6d} messages, {t['missed']} missed, latency "
            f"{t['latency_ms_median']:.1f} ms median, {t['latency_ms_p99']:.1f} ms p99"
        )
    print(
        f"wrote {bag}/{bag.name}.mcap: {', '.join(f'{k} {v}' for k, v in n.items())} samples, "
        f"{len(recorder.stats.gaps)} gaps"
    )
    return 0


def run_info(args: argparse.Namespace) -> int:
    from dvstear.recording.reader import read_recording

    rec = read_recording(args.file)
    streams = {}
    for topic, st in sorted(rec.stamps.items()):
        rate = (len(st) - 1) / ((st[-1] - st[0]) * 1e-9) if len(st) > 1 and st[-1] > st[0] else 0.0
        streams[topic] = {
            "messages": len(st),
            "start_ns": int(st[0]) if len(st) else None,
            "end_ns": int(st[-1]) if len(st) else None,
            "rate_hz": rate,
        }
    doc = {
        "file": str(args.file),
        "truncated": rec.truncated,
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
    for topic, s in streams.items():
        dur = ((s["end_ns"] or 0) - (s["start_ns"] or 0)) * 1e-9
        print(f"  {topic:28s} {s['messages']:7d} messages  {dur:7.2f} s  {s['rate_hz']:6.1f} Hz")
    print(
        f"  gaps: {len(rec.gaps)}"
        + "".join(f"\n    {g['stream']}: {(g['end_ns'] - g['start_ns']) * 1e-9:.3f} s, {g['reason']}" for g in rec.gaps)
    )
    if rec.segments:
        print("  segments: " + ", ".join(f"{s['name']} @ {s['stamp_ns']}" for s in rec.segments))
    return 0


def run_export_csv(args: argparse.Namespace) -> int:
    from dvstear.recording.reader import read_recording

    rec = read_recording(args.file)
    out = args.out or Path(str(_bag_path(args.file)) + "_csv")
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
    print(
        f"wrote {len(written)} CSV files to {out}/ "
        "(columns: stamp_ns, then metres and quaternion xyzw, joint names, or value)"
    )
    return 0
