"""Throughput of the kinematics the recorder and the scripted expert use at 100 Hz per arm.

Prints one line per figure. Run with `make bench` (or `.venv/bin/python benchmarks/bench_kinematics.py`).
"""

from __future__ import annotations

import platform
import time

import numpy as np

from dvstear.geometry import PoseSeries
from dvstear.kinematics import PatientCart, load_psm


def _rate(fn, n: int) -> float:
    fn()  # warm up
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - start)


def main() -> None:
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    rng = np.random.default_rng(0)
    psm = load_psm("psm-si")
    qs = rng.uniform(psm.chain.lower, psm.chain.upper, size=(2000, 6))
    poses = psm.fk(qs)
    it = iter(range(10**9))

    def fk_one() -> None:
        psm.fk(qs[next(it) % 2000])

    def ik_one() -> None:
        i = next(it) % 2000
        psm.ik(poses[i], q_ref=qs[i])

    print(f"PSM FK, single joint vector:        {_rate(fk_one, 5000):10.0f} /s")
    start = time.perf_counter()
    psm.fk(np.tile(qs, (50, 1)))
    print(f"PSM FK, batched (100000 vectors):   {100000 / (time.perf_counter() - start):10.0f} /s")
    print(f"PSM IK (closed form + polish):      {_rate(ik_one, 1000):10.0f} /s")
    cart = PatientCart.si_default()
    q_ecm = np.array([0.0, 0.0, 0.12, 0.0])
    print(f"console chain ecm_T_psm (SUJ+ECM+PSM): {_rate(lambda: cart.ecm_T_psm('PSM1', qs[0], q_ecm), 3000):7.0f} /s")
    stamps = np.arange(0, 60_000_000_000, 10_000_000, dtype=np.int64)  # 60 s at 100 Hz
    series = PoseSeries(stamps, np.repeat(poses[:1], stamps.size, axis=0))
    queries = rng.integers(0, stamps[-1], size=1)
    print(f"PoseSeries.at, one query (60 s @ 100 Hz): {_rate(lambda: series.at(queries[0]), 3000):5.0f} /s")
    # the twin's planning: IK along a smooth trajectory, node after node against psm_ik_track
    from dvstear.kinematics.ik import psm_ik_near, psm_ik_track

    t = np.linspace(0.0, 20.0, 2000)
    q_path = np.stack(
        [0.3 * np.sin(0.3 * t), 0.2 * np.cos(0.2 * t), 0.12 + 0.03 * np.sin(0.5 * t)]
        + [0.8 * np.sin(0.4 * t), 0.5 * np.sin(0.7 * t), 0.4 * np.cos(0.6 * t)],
        axis=1,
    )
    path = psm.fk(q_path)
    start = time.perf_counter()
    prev = psm.ik(path[0])
    for pose in path[1:]:
        prev = psm_ik_near(psm, pose, prev)
    seq = time.perf_counter() - start
    start = time.perf_counter()
    psm_ik_track(psm, path)
    batched = time.perf_counter() - start
    print(
        f"PSM IK along 2000 poses: node by node {2000 / seq:7.0f} /s, psm_ik_track {2000 / batched:7.0f} /s "
        f"({seq / batched:.1f}x)"
    )


if __name__ == "__main__":
    main()
