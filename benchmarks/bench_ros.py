"""How well the ROS sources keep up with the console: the twin as a node, dvstear's robot source reading it.

For each case the twin publishes the console's topics at 100 Hz (``dvstear sim --ros1|--ros2
--no-video``) and the robot source reads them for ``--seconds``; the figures are what a recording
gets: messages per stream, samples missed at 100 Hz, latency from stamp to arrival (median, p99).

Cases: ROS 1 (rospy), ROS 2 with dvstear's single-threaded rclpy executor, and as the baseline in
the same run ROS 2 with rclpy's MultiThreadedExecutor. With ``--video WxH@FPS`` (for example
``960x540@15``) the node also publishes the twin's stereo video and the source reads both: the
figures then add the stereo frames received per second. Each case runs in its own processes (one ROS
version per process). ROS 2 discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).

    .venv/bin/python benchmarks/bench_ros.py [--seconds 10] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import signal
import socket
import subprocess
import sys
import time


def _measure(kind: str, executor: str, seconds: float, warmup_s: float, video: bool = False) -> dict:
    from dvstear.backends import SourceConfig, open_sources
    from dvstear.sources import ros2

    if executor == "multi":

        def multi(ctx):  # type: ignore[no-untyped-def]
            from rclpy.executors import MultiThreadedExecutor

            return MultiThreadedExecutor(context=ctx)

        ros2._executor = multi  # the baseline: rclpy's multi-threaded executor
    with open_sources(kind, SourceConfig(task="wire-chaser", video=video)) as src:
        deadline = time.monotonic() + 60
        while src.robot.latest("PSM1") is None and time.monotonic() < deadline:
            src.robot.read(0.1)
        if video:
            while src.require_video().read(timeout_s=0.5) is None and time.monotonic() < deadline:
                src.robot.read(0.0)
        end = time.monotonic() + warmup_s
        while time.monotonic() < end:
            src.robot.read(0.05)
            if video:
                src.require_video().read(timeout_s=0.0)
        src.robot.assembler.timing.__init__()  # type: ignore[attr-defined]
        frames, first, last = 0, None, None
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            src.robot.read(0.02 if video else 0.05)
            if video:
                f = src.require_video().read(timeout_s=0.0)
                if f is not None:
                    frames += 1
                    first = f.stamp_ns if first is None else first
                    last = f.stamp_ns
        out = src.timing()
        if video:
            span = (last - first) * 1e-9 if first is not None and last is not None and last > first else float("nan")
            out["video"] = {"frames": frames, "stereo_fps": (frames - 1) / span if frames > 1 else 0.0}
        return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_case(kind: str, executor: str, seconds: float, domain: int, video: str | None = None) -> dict:
    env = dict(os.environ)
    core = None
    if kind == "ros1":
        port = _free_port()
        env.update({"ROS_MASTER_URI": f"http://127.0.0.1:{port}", "ROS_HOSTNAME": "127.0.0.1"})
        core = subprocess.Popen(
            [shutil.which("roscore") or "roscore", "-p", str(port)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(3.0)
    else:
        env.update({"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    os.environ.update(env)
    cmd = [sys.executable, "-m", "dvstear.cli.main", "sim", f"--{kind}", "--duration", str(seconds + 60)]
    if video:
        size, fps = video.split("@")
        cmd += ["--resolution", size, "--fps", fps]
    else:
        cmd += ["--no-video"]
    node = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(1) as pool:
            return pool.apply(_measure, (kind, executor, seconds, 3.0, video is not None))
    finally:
        node.send_signal(signal.SIGINT)
        node.wait(timeout=20)
        if core is not None:
            core.terminate()
            core.wait(timeout=20)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--json", action="store_true")
    p.add_argument("--video", help="also publish and read the stereo video, e.g. 960x540@15")
    p.add_argument("--only", choices=["ros1", "ros2"], help="one ROS version (with --video: ros1 by default)")
    args = p.parse_args()
    cases = [("ros1", "rospy"), ("ros2", "single"), ("ros2", "multi")]
    if args.video or args.only:
        cases = [c for c in cases if c[0] == (args.only or "ros1") and c[1] != "multi"]
    out = {}
    for i, (kind, executor) in enumerate(cases):
        t = run_case(kind, executor, args.seconds, domain=150 + i, video=args.video)
        streams = {k: v for k, v in t.items() if k.endswith("measured_cp")}
        out[f"{kind}/{executor}"] = {
            "messages": sum(v["messages"] for v in streams.values()),
            "expected": round(100 * args.seconds) * len(streams),
            "missed": sum(v["missed"] for v in streams.values()),
            "latency_ms_median": max(v["latency_ms_median"] for v in streams.values()),
            "latency_ms_p99": max(v["latency_ms_p99"] for v in streams.values()),
            **({"video": t["video"], "video_published": args.video} if "video" in t else {}),
        }
    base = out["ros2/multi"]["messages"] if "ros2/multi" in out else max(v["messages"] for v in out.values())
    base = base or 1
    for v in out.values():
        v["messages_vs_multithreaded"] = v["messages"] / base
    if args.json:
        print(json.dumps(out))
        return
    print(f"ROS sources reading the twin node's 100 Hz console topics for {args.seconds:g} s (ECM, PSM1, PSM3 poses):")
    for name, v in out.items():
        print(
            f"  {name:12s} {v['messages']:6d} of {v['expected']} messages ({v['messages_vs_multithreaded']:.1f}x the "
            f"multi-threaded executor), {v['missed']} missed, latency median {v['latency_ms_median']:.1f} ms, "
            f"p99 {v['latency_ms_p99']:.1f} ms"
        )
        if "video" in v:
            vid = v["video"]
            print(f"  {'':12s} video {v['video_published']}: {vid['frames']} stereo frames, {vid['stereo_fps']:.1f} /s")


if __name__ == "__main__":
    main()
