"""How well the ROS sources keep up with the console: the twin as a node, dvstear's robot source reading it.

For each case the twin publishes the console's topics at 100 Hz (``dvstear sim --ros1|--ros2
--no-video``) and the robot source reads them for ``--seconds``; the figures are what a recording
gets: messages per stream, samples missed at 100 Hz, latency from stamp to arrival (median, p99).

Cases: ROS 1 (rospy), ROS 2 with dvstear's single-threaded rclpy executor, and as the baseline in
the same run ROS 2 with rclpy's MultiThreadedExecutor. Each case runs in its own processes (one ROS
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


def _measure(kind: str, executor: str, seconds: float, warmup_s: float) -> dict:
    from dvstear.sources import ros2
    from dvstear.sources.factory import SourceConfig, open_sources

    if executor == "multi":

        def multi(ctx):  # type: ignore[no-untyped-def]
            from rclpy.executors import MultiThreadedExecutor

            return MultiThreadedExecutor(context=ctx)

        ros2._executor = multi  # the baseline: rclpy's multi-threaded executor
    with open_sources(kind, SourceConfig(task="wire-chaser", video=False)) as src:
        deadline = time.monotonic() + 60
        while src.robot.latest("PSM1") is None and time.monotonic() < deadline:
            src.robot.read(0.1)
        end = time.monotonic() + warmup_s
        while time.monotonic() < end:
            src.robot.read(0.05)
        src.robot.assembler.timing.__init__()  # type: ignore[attr-defined]
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            src.robot.read(0.05)
        return src.timing()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_case(kind: str, executor: str, seconds: float, domain: int) -> dict:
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
    node = subprocess.Popen(
        [sys.executable, "-m", "dvstear.cli.main", "sim", f"--{kind}", "--no-video", "--duration", str(seconds + 40)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(1) as pool:
            return pool.apply(_measure, (kind, executor, seconds, 3.0))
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
    args = p.parse_args()
    cases = [("ros1", "rospy"), ("ros2", "single"), ("ros2", "multi")]
    out = {}
    for i, (kind, executor) in enumerate(cases):
        t = run_case(kind, executor, args.seconds, domain=150 + i)
        streams = {k: v for k, v in t.items() if k.endswith("measured_cp")}
        out[f"{kind}/{executor}"] = {
            "messages": sum(v["messages"] for v in streams.values()),
            "expected": round(100 * args.seconds) * len(streams),
            "missed": sum(v["missed"] for v in streams.values()),
            "latency_ms_median": max(v["latency_ms_median"] for v in streams.values()),
            "latency_ms_p99": max(v["latency_ms_p99"] for v in streams.values()),
        }
    base = out["ros2/multi"]["messages"] or 1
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


if __name__ == "__main__":
    main()
