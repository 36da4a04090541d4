"""The executor (dvstear.parallel) on a real Dask LocalCluster: results by key, written atomically,
reused on a second run; a task's own failure reported with its identity while the others finish."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dvstear.parallel import ExecutorConfig, Job, ParallelError, run_jobs
from tests.parallel import jobs

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.xdist_group("dask")


def _graph(log: Path) -> list[Job]:
    squares = [Job(f"square/{x}", jobs.square, (x, str(log)), identity={"x": x}) for x in range(4)]
    return [*squares, Job("total", jobs.total, deps=tuple(j.key for j in squares))]


@pytest.mark.slow
def test_a_graph_runs_its_results_are_kept_and_a_second_run_reuses_them(tmp_path):
    log = tmp_path / "runs.log"
    lines: list[str] = []
    report = run_jobs(_graph(log), tmp_path / "out", ExecutorConfig(workers=2), lines.append, name="t")
    assert report.results == {"square/0": 0, "square/1": 1, "square/2": 4, "square/3": 9, "total": 14}
    assert set(report.wall_s) == set(report.results) and all(v >= 0 for v in report.wall_s.values())
    assert json.loads((tmp_path / "out/.tasks/square/3.json").read_text())["result"] == 9
    assert not list((tmp_path / "out/.tasks").rglob("*.part"))  # written whole
    assert any("dashboard http" in line for line in lines)
    assert len(log.read_text().splitlines()) == 4
    again: list[str] = []
    report = run_jobs(_graph(log), tmp_path / "out", ExecutorConfig(workers=2), again.append, name="t")
    assert report.reused == 5 and report.results["total"] == 14
    assert "5 of 5 tasks already done" in again[0]
    assert len(log.read_text().splitlines()) == 4  # nothing ran again


def test_a_failing_task_is_reported_with_its_identity_and_the_others_finish(tmp_path):
    graph = [
        Job("ok/1", jobs.square, (3,), identity={"robot": 1}),
        Job("bad/2", jobs.fails, (2,), identity={"robot": 2, "seed": 1002}),
        Job("after-bad", jobs.total, deps=("bad/2",)),
        Job("after-ok", jobs.total, deps=("ok/1",)),
    ]
    report = run_jobs(graph, tmp_path / "out", ExecutorConfig(workers=2), lambda _m: None)
    assert report.results == {"ok/1": 9, "after-ok": 9}
    assert report.failed["bad/2"]["identity"] == {"robot": 2, "seed": 1002}
    assert "the twin of robot 2 fell over" in report.failed["bad/2"]["error"]
    assert "after-bad" in report.not_run
    with pytest.raises(ParallelError, match=r"bad/2 \(robot 2, seed 1002\): RuntimeError"):
        report.raise_for_failures()


SCRIPT = """
import sys
from dvstear.parallel import ExecutorConfig, Job, run_jobs
from tests.parallel import jobs
out, log, flag = sys.argv[1:4]
# the later squares take a second: the interrupt comes while they run (or after: either way what
# finished is on disk and not run again)
graph = [Job(f"square/{x}", jobs.square, (x, log, 0.0 if x < 2 else 1.0)) for x in range(6)]
graph.append(Job("gate", jobs.wait_for, (flag, 7)))
report = run_jobs(graph, out, ExecutorConfig(workers=2), print, name="resume")
print("RESULTS", sorted(report.results.items()))
"""


@pytest.mark.slow
def test_an_interrupted_run_continues_from_what_was_done(tmp_path):
    """Ctrl-C (SIGINT) in the middle: what finished is on disk; the same command again reuses it and
    runs only the rest (each finished task ran once)."""
    out, log, flag = tmp_path / "out", tmp_path / "runs.log", tmp_path / "go"
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'src'}"}
    cmd = [sys.executable, "-c", SCRIPT, str(out), str(log), str(flag)]
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 240
    while len(list((out / ".tasks" / "square").glob("*.json"))) < 2:
        assert first.poll() is None and time.monotonic() < deadline, first.communicate()[0][-3000:]
        time.sleep(0.1)
    first.send_signal(signal.SIGINT)
    text = first.communicate(timeout=120)[0]
    assert first.returncode != 0, text
    done = {p.stem for p in (out / ".tasks" / "square").glob("*.json")}
    assert {"0", "1"} <= done
    flag.touch()
    second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    assert f"{len(done)} of 7 tasks already done" in second.stdout
    assert "RESULTS [('gate', 7), ('square/0', 0), ('square/1', 1), ('square/2', 4)" in second.stdout
    runs = log.read_text().splitlines()
    for x in done:  # a finished task never ran again
        assert sum(line.startswith(f"square {x} ") for line in runs) == 1


WRITER = """
import sys
import numpy as np
from dvstear.sim import cache as tw
key, n = sys.argv[1], int(sys.argv[2])
t = np.linspace(0.0, 1.0, 50)
for k in range(n):
    tw._plan_cache_write(key, t, {"PSM1": np.full((50, 6), float(k % 7)), "PSM3": np.zeros((50, 6))})
    got = tw._plan_cache_read(key, t, ("PSM1", "PSM3"))
    assert got is None or np.unique(got["PSM1"]).size == 1, "half an entry"  # whole, or not there
"""


def test_the_twins_plan_cache_is_safe_with_several_workers_writing_at_once(tmp_path):
    """Two worker processes write and read the same plan entries at once (and prune): every entry
    read is whole, nothing fails."""
    env = {**os.environ, "DVSTEAR_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT / "src")}
    procs = [
        subprocess.Popen([sys.executable, "-c", WRITER, "same-run", "150"], env=env, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-2000:]
    assert not list((tmp_path / "cache").rglob("*.tmp*"))  # no temporary left behind


def test_the_papers_measurements_are_a_graph_of_tasks(tmp_path):
    from dvstear.eval.paper import PaperConfig, paper_jobs

    jobs_ = {j.key: j for j in paper_jobs(PaperConfig(out=tmp_path, quick=True))}
    assert set(jobs_) == {
        "calibration", "expert", "table_i", "table_v",
        "ghosts/B/rigid", "ghosts/B/pose", "ghosts/C/rigid", "ghosts/C/pose",
    }  # fmt: skip
    assert jobs_["table_v"].deps == ("calibration",) and jobs_["table_i"].deps == ("expert",)
    assert all(jobs_[k].deps == ("expert",) for k in jobs_ if k.startswith("ghosts/"))
    rigid = paper_jobs(PaperConfig(out=tmp_path, quick=True, correction="rigid"))
    assert sorted(j.key for j in rigid if j.key.startswith("ghosts/")) == ["ghosts/B/rigid", "ghosts/C/rigid"]
