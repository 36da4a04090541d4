"""Recording throughput: sustained rate and CPU use for three arms at 100 Hz, and the headroom;
with a pose-dependent correction, the task poses a stack at a time against one by one (the same run).

Run: .venv/bin/python benchmarks/bench_recording.py [--seconds 10]. Prints one line per figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

import dvstear.recording.recorder as recorder_module
from dvstear.kinematics.correction import JointCorrection
from dvstear.recording.reader import read_recording
from dvstear.recording.recorder import Recorder, recording_metadata
from dvstear.recording.writer import RecordingWriter
from dvstear.sim import DVRKTwin, SimRobotSource, SimVideoSource
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.oracle import oracle_calibration
from dvstear.sources import ManualClock, MonotonicClock


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _pose_dependent(cal, twin):  # type: ignore[no-untyped-def]
    """The oracle's calibration with a pose-dependent correction on each PSM (a correction of a few
    tenths of a degree and millimetres, sag and backlash: every term evaluated)."""
    joint = {}
    for psm in twin.psm_names:
        j = JointCorrection.identity(twin.cart.psm(psm))
        joint[psm] = dataclasses.replace(
            j,
            offset=np.array([0.003, -0.002, 0.001]),
            scale=np.array([0.01, -0.01, 0.005]),
            sag_per_m=0.05,
            backlash=np.deg2rad([0.3, 0.3]),
            wrist_backlash=np.deg2rad([1.0, 1.0]),
        )
    return dataclasses.replace(cal, joint=joint)


def run(seconds: float, realtime: bool, out: Path, pose: bool = False) -> tuple[int, float, float, float]:
    twin = DVRKTwin(task="pick-and-place", setup="A", endoscope=EndoscopeConfig(width=640, height=360))
    clock = MonotonicClock() if realtime else ManualClock(twin.epoch_ns)
    with SimRobotSource(twin, clock=clock) as robot, SimVideoSource(twin, clock=clock) as video:
        cal = oracle_calibration(twin, robot, video, twin.psm_names)
        if pose:
            cal = _pose_dependent(cal, twin)
        writer = RecordingWriter(out, twin.psm_names, recording_metadata(cal, twin.task.raw, {}, "A", clock.now_ns()))
        rec = Recorder(robot, writer, cal, twin.task.name, twin.psm_names)
        c0, w0, t0 = cpu_s(), time.perf_counter(), clock.now_ns()
        while clock.now_ns() - t0 < seconds * 1e9:
            rec.step(0.02)
        rec.close()
        c1, w1 = cpu_s(), time.perf_counter()
    n = sum(rec.stats.samples.values())
    return n, (clock.now_ns() - t0) * 1e-9, w1 - w0, c1 - c0


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as tmp:
        n, sim_s, wall, cpu = run(args.seconds, True, Path(tmp) / "rt")
        rec = read_recording(Path(tmp) / "rt")
        st = rec.stamps["/PSM1/task_cp"]
        print(
            f"real time, 3 arms at 100 Hz for {sim_s:.1f} s: {n / sim_s:.0f} samples/s recorded "
            f"({n} samples, max gap between PSM1 samples {np.diff(st).max() / 1e6:.0f} ms), "
            f"CPU {100 * cpu / wall:.0f} % of one core "
            f"(recorder + simulated robot in one process)"
        )
        n, sim_s, wall, cpu = run(args.seconds, False, Path(tmp) / "fast")
        print(
            f"as fast as possible: {n / wall:.0f} samples/s = "
            f"{n / wall / 300:.1f}x the 300 samples/s of three arms at 100 Hz"
        )
        # a pose-dependent correction: eq. 1 redoes the arm from corrected joints for every sample
        rates = {}
        for batch in (1, recorder_module.TASK_BATCH):
            saved, recorder_module.TASK_BATCH = recorder_module.TASK_BATCH, batch
            try:
                n, sim_s, wall, cpu = run(args.seconds, False, Path(tmp) / f"pose{batch}", pose=True)
            finally:
                recorder_module.TASK_BATCH = saved
            rates[batch] = n / wall
            print(
                f"pose-dependent correction, task poses {batch} sample(s) at a time: {n / wall:.0f} samples/s = "
                f"{n / wall / 300:.1f}x real time"
            )
        print(f"stacked against one by one: {rates[recorder_module.TASK_BATCH] / rates[1]:.2f}x")


if __name__ == "__main__":
    main()
