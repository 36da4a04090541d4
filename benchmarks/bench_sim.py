"""Simulator throughput: stereo endoscope frames per second, and robot samples per second.

Run: .venv/bin/python benchmarks/bench_sim.py [--frames N]. Prints one line per figure. The fast
renderer against the canvas renderer in the same run; ``dvstear bench sim`` adds the moving endoscope.
"""

from __future__ import annotations

import argparse
import platform
import time

from dvstear.sim import DVRKTwin, SimRobotSource
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.render import EndoscopeRenderer
from dvstear.sources import ManualClock


def bench_video(width: int, height: int, frames: int, kind: str = "fast") -> None:
    twin = DVRKTwin(
        task="pick-and-place", setup="A", endoscope=EndoscopeConfig(width=width, height=height, renderer=kind)
    )
    renderer = EndoscopeRenderer(twin)
    info = renderer.ctx.info
    renderer.render(twin.epoch_ns)  # warm up (shader compile, caches)
    start = time.perf_counter()
    for i in range(frames):
        renderer.render(twin.epoch_ns + i * 33_333_333, i)
    elapsed = time.perf_counter() - start
    rate = frames / elapsed
    gl = info["GL_RENDERER"]
    print(f"{kind:6s} stereo frames at {width}x{height} per eye: {rate:6.2f} /s ({1e3 / rate:.0f} ms per pair) [{gl}]")
    renderer.release()


def bench_robot(seconds: float) -> None:
    twin = DVRKTwin(task="wire-chaser", setup="A")
    clock = ManualClock(twin.epoch_ns)
    with SimRobotSource(twin, clock=clock) as src:
        src.read()
        start = time.perf_counter()
        clock.advance(int(seconds * 1e9))
        n = len(src.read())
        elapsed = time.perf_counter() - start
    print(
        f"robot source (ECM + PSM1 + PSM3 + buttons): {n / elapsed:8.0f} messages/s "
        f"= {n / 3 / elapsed / 100:.1f}x real time at 100 Hz"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, python {platform.python_version()}")
    bench_robot(10.0)
    for w, h in ((1280, 720), (1920, 1080)):
        for renderer in ("fast", "canvas"):  # the canvas renderer is the baseline, in the same run
            bench_video(w, h, args.frames, renderer)
    print("(the endoscope still; `dvstear bench sim` measures it moving too)")


if __name__ == "__main__":
    main()
