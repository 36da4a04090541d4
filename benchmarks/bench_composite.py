"""Compositing speed: both ghosts onto stereo 1080p frames (ours, a full-frame baseline, a plain copy).

Run: .venv/bin/python benchmarks/bench_composite.py [--frames 300]  (also `dvstear bench composite`).
"""

from __future__ import annotations

import argparse
import platform

from dvstear.playback.bench import bench_composite


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, python {platform.python_version()}")
    for samples in (0, 4):
        r = bench_composite(frames=args.frames, samples=samples)
        print(
            f"1920x1080 stereo, MSAA {r['msaa_samples']}, {r['gl_renderer']}:\n"
            f"  ours      {r['stereo_fps']:7.1f} stereo frames/s  (latency median {r['latency_ms']['median']:.2f} ms,"
            f" p99 {r['latency_ms']['p99']:.2f} ms;"
            f" tiles cover {100 * r['tile_fraction_of_frame_mean']:.1f} % of a frame)\n"
            f"  baseline  {r['baseline_stereo_fps']:7.1f} stereo frames/s"
            "  (whole frame rasterised, read back, float blend)\n"
            f"  copy      {r['copy_stereo_fps']:7.1f} stereo frames/s  (the two frames copied: the floor)"
        )


if __name__ == "__main__":
    main()
