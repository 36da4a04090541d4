"""The Monte Carlo on one and on N local Dask workers: the wall time, the speed-up, the same figures.

Runs ``dvstear eval montecarlo --robots R`` (the quick protocol, robot seeds 1000 and up, setups B
and C, the three corrections) twice in one go, each in its own output folder and with its own empty
twin cache (neither run reuses the other's plans): on 1 local worker, then on ``--workers``. Prints
the wall times, their ratio, the executor's own speed-up estimate (the tasks' summed time over the
wall time), and whether the figures of the two runs are identical (they must be).

    .venv/bin/python benchmarks/bench_parallel.py [--robots 8] [--workers 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _run(robots: int, workers: int, root: Path) -> tuple[float, dict]:
    out, cache = root / f"w{workers}", root / f"cache{workers}"
    env = {**os.environ, "DVSTEAR_CACHE_DIR": str(cache)}
    cmd = [sys.executable, "-m", "dvstear.cli.main", "eval", "montecarlo", "--robots", str(robots)]
    cmd += ["--workers", str(workers), "--out", str(out), "--json"]
    start = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        sys.exit(f"montecarlo on {workers} worker(s) failed:\n{done.stderr[-3000:]}")
    return wall, json.loads(done.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-parallel-") as tmp:
        root = Path(tmp)
        one_s, one = _run(args.robots, 1, root)
        many_s, many = _run(args.robots, args.workers, root)
    figures = [{k: v for k, v in d.items() if k != "execution"} for d in (one, many)]
    doc = {
        "machine": f"{platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "robots": args.robots,
        "tasks": one["execution"]["tasks"],
        "one_worker_s": one_s,
        f"{args.workers}_workers_s": many_s,
        "speedup": one_s / many_s,
        "executor_speedup_estimate": many["execution"]["speedup_vs_one_worker"],
        "figures_identical": json.dumps(figures[0], sort_keys=True) == json.dumps(figures[1], sort_keys=True),
        "headline": many["headline"],
    }
    if args.json:
        print(json.dumps(doc, indent=2))
        return
    print(f"eval montecarlo --robots {args.robots} ({doc['tasks']} tasks) on {doc['machine']}")
    print(f"  1 local worker:  {one_s:7.1f} s")
    print(
        f"  {args.workers} local workers: {many_s:7.1f} s   speed-up {doc['speedup']:.2f}x "
        f"(the executor's estimate {doc['executor_speedup_estimate']:.2f}x)"
    )
    print(f"  figures identical: {doc['figures_identical']}")


if __name__ == "__main__":
    main()
