"""The Monte Carlo on a real Dask cluster (a ``dask scheduler`` and two ``dask worker`` processes on
localhost, started as a lab would), one worker SIGKILLed in the middle of a robot's session (and a
new one started, as a supervisor would): the run completes, each task counted once, and the robot
whose session was killed has the figures of the same robot run on one local worker, to the last
digit."""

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
MC = ["eval", "montecarlo", "--robots", "2", "--setups", "B", "--corrections", "rigid", "--json"]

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

        workers = [worker("w0"), worker("w1")]
        procs += workers
        out = tmp_path / "cluster"
        run = subprocess.Popen(
            [sys.executable, "-m", "dvstear.cli.main", *MC, "--scheduler", address, "--out", str(out)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # both robots' sessions under way (each worker has one): kill one worker in the middle of it
        deadline = time.monotonic() + 600
        while not all((out / f"seed{s}" / "rig" / "left.yaml").exists() for s in (1000, 1001)):
            assert run.poll() is None, run.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "the robots' sessions did not start"
            time.sleep(0.2)
        # which robot's session the worker about to be killed is running (the scheduler knows)
        from distributed import Client

        with Client(address, timeout="30s") as client:
            names = {a: w["name"] for a, w in client.scheduler_info()["workers"].items()}
            doing = {names.get(a): keys for a, keys in client.processing().items()}
        killed = sorted({int(str(k).split("seed")[1].split("/")[0]) for k in doing.get("w0", ()) if "seed" in str(k)})
        assert killed, doing
        workers[0].send_signal(signal.SIGKILL)
        workers[0].wait(timeout=30)
        procs.append(worker("w2"))  # started again, as a nanny or a lab's supervisor would
        stdout, stderr = run.communicate(timeout=900)
        assert run.returncode == 0, stderr[-3000:]
        on_cluster = json.loads(stdout)
        assert on_cluster["execution"]["where"] == f"the cluster at {address}"
        assert sorted(on_cluster["execution"]["task_wall_s"]) == [
            "seed1000/B", "seed1000/robot", "seed1001/B", "seed1001/robot"
        ]  # fmt: skip
        assert len(on_cluster["runs"]) == 2  # each counted once
    finally:
        for p in procs:
            p.kill()
            p.wait(timeout=30)
    # the killed robot alone on one local worker (each robot's figures depend on its seed only)
    one = [*MC[:3], "1", "--first-robot", str(killed[0]), *MC[4:]]
    local = subprocess.run(
        [sys.executable, "-m", "dvstear.cli.main", *one, "--workers", "1", "--out", str(tmp_path / "local")],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert local.returncode == 0, local.stderr[-3000:]
    on_one = json.loads(local.stdout)
    assert on_one["execution"]["where"] == "1 local worker(s)"
    rows = [r for r in on_cluster["runs"] if r["seed"] == killed[0]]
    assert rows and json.dumps(rows, sort_keys=True) == json.dumps(on_one["runs"], sort_keys=True)
