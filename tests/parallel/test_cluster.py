"""The Monte Carlo on a real Dask cluster (a ``dask scheduler`` and two ``dask worker`` processes on
localhost, started as a lab would), the worker running a robot's session SIGKILLed in the middle of
it (and a new one started, as a supervisor would): the run completes on the workers left, each task
counted once, and the robot whose session was killed has the figures of the same robot run on one
local worker, to the last digit."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DASK = Path(sys.executable).parent / "dask"
# one robot (its session, then its setup B): the kill, the retry elsewhere and the figures are the
# same with more robots, at a robot's session (most of a minute here) each
MC = ["eval", "montecarlo", "--robots", "1", "--setups", "B", "--corrections", "rigid", "--json"]

# the ROS tests' group: never beside them (the cluster's CPU-bound workers starve their real-time
# nodes' niced video processes on two cores, and each waits for the other)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("ros-realtime")]


def _env() -> dict[str, str]:
    # the workers as a nanny would start them: one thread per BLAS (the figures do not depend on it)
    one = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    return {**os.environ, **one, "PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}{ROOT}"}


def test_montecarlo_on_a_cluster_with_a_worker_killed_equals_one_local_worker(tmp_path):
    env = _env()
    sf = tmp_path / "scheduler.json"
    procs: list[subprocess.Popen] = []
    try:
        procs.append(
            subprocess.Popen(
                [str(DASK), "scheduler", "--scheduler-file", str(sf), "--port", "0", "--no-dashboard"],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        deadline = time.monotonic() + 120
        while not sf.exists():
            assert time.monotonic() < deadline, "the dask scheduler did not start"
            time.sleep(0.2)
        address = json.loads(sf.read_text())["address"]

        def worker(name: str) -> subprocess.Popen:
            return subprocess.Popen(
                [str(DASK), "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", name],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )

        workers = {name: worker(name) for name in ("w0", "w1")}
        procs += workers.values()
        out = tmp_path / "cluster"
        run = subprocess.Popen(
            [sys.executable, "-m", "dvstear.cli.main", *MC, "--scheduler", address, "--out", str(out)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # the robot's session under way (its camera calibration written): kill its worker in the middle of it
        deadline = time.monotonic() + 600
        while not (out / "seed1000" / "rig" / "left.yaml").exists():
            assert run.poll() is None, run.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "the robot's session did not start"
            time.sleep(0.2)
        # which worker runs it (the scheduler knows)
        from distributed import Client

        with Client(address, timeout="30s") as client:
            names = {a: w["name"] for a, w in client.scheduler_info()["workers"].items()}
            doing = {names.get(a): keys for a, keys in client.processing().items()}
        busy = [name for name, keys in doing.items() if any("seed1000/robot" in str(k) for k in keys)]
        assert len(busy) == 1 and busy[0] in workers, doing
        workers[busy[0]].send_signal(signal.SIGKILL)
        workers[busy[0]].wait(timeout=30)
        procs.append(worker("w2"))  # started again, as a nanny or a lab's supervisor would
        stdout, stderr = run.communicate(timeout=900)
        assert run.returncode == 0, stderr[-3000:]
        on_cluster = json.loads(stdout)
        assert on_cluster["execution"]["where"] == f"the cluster at {address}"
        assert sorted(on_cluster["execution"]["task_wall_s"]) == ["seed1000/B", "seed1000/robot"]
        assert len(on_cluster["runs"]) == 1  # counted once
    finally:
        for p in procs:
            p.kill()
            p.wait(timeout=30)
    # the same robot on one local worker
    local = subprocess.run(
        [sys.executable, "-m", "dvstear.cli.main", *MC, "--workers", "1", "--out", str(tmp_path / "local")],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert local.returncode == 0, local.stderr[-3000:]
    on_one = json.loads(local.stdout)
    assert on_one["execution"]["where"] == "1 local worker(s)"
    rows = [r for r in on_cluster["runs"] if r["seed"] == 1000]
    assert rows and json.dumps(rows, sort_keys=True) == json.dumps(on_one["runs"], sort_keys=True)
