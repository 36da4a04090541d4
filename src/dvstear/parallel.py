"""One executor for the embarrassingly parallel jobs: Dask distributed.

The Monte Carlo (a task per robot, then one per robot and setup), the paper's tables, the error
budget and the simulated study are graphs of independent tasks. They run on a Dask cluster: by
default a ``LocalCluster`` with one worker process per core (nothing to start), or the cluster of
``--scheduler tcp://HOST:8786`` that a lab started with ``dask scheduler`` and ``dask worker``
(the output folder then on a filesystem every worker sees).

What this module adds to Dask, and nothing else:

- **identity, not order**: a task is named by what it computes (``seed1000/B``), and seeds itself
  from that (the callers' functions take the robot, setup, participant); the same figures
  wherever and in whatever order it ran;
- **results on disk, atomically**: each finished task's JSON result is written to
  ``OUT/.tasks/<key>.json`` (a temporary file renamed into place); a run started again with the
  same folder reuses them (and says how many), so an interrupted run continues;
- **faults**: a worker that dies (SIGKILL, out of memory) is Dask's to handle: its tasks run again
  on another worker (the scheduler's ``allowed-failures``), and a result is counted once (by key).
  A task that fails for a reason of its own is reported with its identity and traceback; the
  others finish, and the tasks that needed it are reported as not run;
- **what a user sees**: one line per change (tasks done of all, running, the slowest running with
  its time so far), the dashboard's address once, each task's wall time, and at the end the
  speed-up against one worker (the sum of the tasks' times over the wall time);
- **Ctrl-C**: stops the run at once (the running tasks cancelled, the workers closed); what
  finished is on disk and the same command again continues from it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dvstear.errors import DvstearError

log = logging.getLogger(__name__)

__all__ = ["ExecutorConfig", "Job", "JobsReport", "ParallelError", "run_jobs"]


class ParallelError(DvstearError):
    """Tasks failed (each named with its identity), or the cluster could not be reached."""


@dataclass(frozen=True)
class ExecutorConfig:
    """Where the tasks run: ``workers`` local processes (None: one per core), or the cluster at
    ``scheduler`` (``tcp://HOST:8786``; ``workers`` then means nothing)."""

    workers: int | None = None
    scheduler: str | None = None
    #: how often the progress line may change (s)
    progress_s: float = 2.0

    def describe(self) -> str:
        return f"the cluster at {self.scheduler}" if self.scheduler else f"{self.local_workers()} local worker(s)"

    def local_workers(self) -> int:
        return max(1, int(self.workers or os.cpu_count() or 1))


@dataclass(frozen=True)
class Job:
    """One task: ``fn(*args, **kwargs, upstream={key: result})`` (``upstream`` only when ``deps``).

    ``fn`` is a module-level function (it is pickled to the workers) returning something JSON can
    write; ``key`` names what it computes (``/`` makes folders); ``identity`` is what a failure
    is reported with (robot, seed, setup, participant).
    """

    key: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    deps: tuple[str, ...] = ()
    identity: dict[str, Any] = field(default_factory=dict)


@dataclass
class JobsReport:
    results: dict[str, Any]
    wall_s: dict[str, float]
    failed: dict[str, dict[str, Any]]
    not_run: dict[str, str]
    reused: int
    elapsed_s: float
    where: str
    dashboard: str | None = None
    #: the tasks this run ran (not reused from an earlier one)
    ran: set[str] = field(default_factory=set)

    @property
    def speedup(self) -> float | None:
        """The tasks' summed wall time over the run's (what one worker would have taken, roughly)."""
        ran = [v for k, v in self.wall_s.items() if k in self.ran]
        return sum(ran) / self.elapsed_s if ran and self.elapsed_s > 0 else None

    def to_dict(self) -> dict[str, Any]:
        """What the JSON of a run keeps of its execution (beside its figures, never in them)."""
        return {
            "where": self.where,
            "tasks": len(self.results) + len(self.failed) + len(self.not_run),
            "reused": self.reused,
            "elapsed_s": self.elapsed_s,
            "speedup_vs_one_worker": self.speedup,
            "task_wall_s": dict(sorted(self.wall_s.items())),
            "failed": self.failed,
            "not_run": self.not_run,
        }

    def raise_for_failures(self) -> None:
        if self.failed or self.not_run:
            lines = [f"{k} ({_who(v['identity'])}): {v['error']}" for k, v in self.failed.items()]
            lines += [f"{k}: not run ({why})" for k, why in self.not_run.items()]
            raise ParallelError(
                f"{len(self.failed)} task(s) failed, {len(self.not_run)} not run; the others finished and "
                "are kept (run again with the same output folder to retry only these):\n  " + "\n  ".join(lines)
            )


def _who(identity: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in identity.items()) or "no identity"


def _result_path(out: Path, key: str) -> Path:
    return out / ".tasks" / f"{key}.json"


def _write_atomic(path: Path, doc: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    tmp.write_text(json.dumps(doc, indent=1, default=float), encoding="utf-8")
    os.replace(tmp, path)  # a reader sees the old file or the whole new one, never half


def _run_one(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any], **upstream: Any) -> dict[str, Any]:
    """On the worker: the task, timed, and the worker it ran on (its own failure travels as an
    exception to the client)."""
    start = time.perf_counter()
    # each dependency comes as this function's own return (a future's) or as {"result": ...} (reused)
    extra = {"upstream": {k: v["result"] for k, v in upstream.items()}} if upstream else {}
    result = fn(*args, **kwargs, **extra)
    return {"result": result, "wall_s": time.perf_counter() - start, "pid": os.getpid()}


def _client(cfg: ExecutorConfig) -> tuple[Any, Any]:
    """(client, cluster or None) for ``cfg``: the scheduler named, or a new LocalCluster."""
    from distributed import Client, LocalCluster

    if not log.isEnabledFor(logging.INFO):  # the scheduler's and workers' chatter only with -v
        for name in ("distributed", "distributed.scheduler", "distributed.nanny", "distributed.core"):
            logging.getLogger(name).setLevel(logging.WARNING)
        logging.getLogger("bokeh").setLevel(logging.ERROR)  # the dashboard's server: its host warning

    if cfg.scheduler:
        try:
            return Client(cfg.scheduler, timeout="20s"), None
        except OSError as exc:
            raise ParallelError(
                f"no Dask scheduler answers at {cfg.scheduler} ({exc}); start one with `dask scheduler` and "
                "workers with `dask worker " + cfg.scheduler + "`"
            ) from None
    cluster = LocalCluster(
        n_workers=cfg.local_workers(),
        threads_per_worker=1,  # the twin's tasks are CPU-bound Python: one per process
        processes=True,
        dashboard_address=":0",
        silence_logs=logging.ERROR,
    )
    return Client(cluster), cluster


def run_jobs(
    jobs: Sequence[Job],
    out: str | os.PathLike[str],
    cfg: ExecutorConfig | None = None,
    say: Callable[[str], None] = print,
    name: str = "tasks",
) -> JobsReport:
    """Run ``jobs`` (a graph by their ``deps``) on the cluster of ``cfg``; results kept in ``out``.

    A job whose result is already in ``out/.tasks/`` is not run again. Failures do not stop the
    others: the report says which failed (with identity and error) and which did not run for it.
    """
    cfg = cfg or ExecutorConfig()
    root = Path(out)
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError("job keys must be unique")
    by_key = {j.key: j for j in jobs}
    for j in jobs:
        missing = [d for d in j.deps if d not in by_key]
        if missing:
            raise ValueError(f"job {j.key} depends on unknown jobs {missing}")
    results: dict[str, Any] = {}
    wall: dict[str, float] = {}
    for key in keys:
        f = _result_path(root, key)
        if f.is_file():
            try:
                doc = json.loads(f.read_text(encoding="utf-8"))
                results[key], wall[key] = doc["result"], float(doc["wall_s"])
            except (OSError, ValueError, KeyError):
                log.warning("%s: unreadable, the task runs again", f)
    reused = len(results)
    todo = [j for j in jobs if j.key not in results]
    start = time.monotonic()
    report = JobsReport(results, wall, {}, {}, reused, 0.0, cfg.describe())
    if reused:
        say(f"{name}: {reused} of {len(jobs)} tasks already done in {root} (reused)")
    if not todo:
        report.elapsed_s = time.monotonic() - start
        return report
    client, cluster = _client(cfg)
    try:
        report.dashboard = client.dashboard_link
        say(f"{name}: {len(todo)} tasks on {cfg.describe()}; dashboard {client.dashboard_link}")
        with _interruptible() as interrupted:
            try:
                _drive(client, todo, by_key, root, report, say, name, cfg.progress_s, interrupted)
            except KeyboardInterrupt:
                say(f"{name}: interrupted; {len(report.results)} of {len(jobs)} tasks done are kept in {root}")
                raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close(timeout=20)
    report.elapsed_s = time.monotonic() - start
    speed = report.speedup
    say(
        f"{name}: {len(report.ran)} tasks in {report.elapsed_s:.0f} s on {cfg.describe()}"
        + (f", {speed:.2f}x one worker (their summed time {sum(wall[k] for k in report.ran):.0f} s)" if speed else "")
        + (f"; {len(report.failed)} failed" if report.failed else "")
    )
    return report


@contextlib.contextmanager
def _interruptible() -> Iterator[threading.Event]:
    """Ctrl-C (SIGINT) as an event the driving loop checks: a KeyboardInterrupt raised inside a
    Dask client call can be caught there (seen: the run went on waiting for its last task), so the
    signal only sets the event and the loop raises the interrupt in our own code."""
    event = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield event
        return
    previous = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, lambda _sig, _frame: event.set())
    try:
        yield event
    finally:
        signal.signal(signal.SIGINT, previous)


def _executing(client: Any, processing: set[str]) -> set[str]:
    """Of the keys handed to workers, those they are executing now (their call stacks); all of them
    if the workers cannot say."""
    try:
        stacks = client.call_stack()
    except Exception:
        return processing
    return {k for keys in stacks.values() for k in keys} & processing


def _drive(
    client: Any,
    todo: list[Job],
    by_key: dict[str, Job],
    root: Path,
    report: JobsReport,
    say: Callable[[str], None],
    name: str,
    progress_s: float,
    interrupted: threading.Event | None = None,
) -> None:
    from distributed import as_completed

    futures: dict[str, Any] = {}

    def submit(job: Job) -> None:
        upstream: dict[str, Any] = {}
        for d in job.deps:
            if d in report.results:
                upstream[d] = {"result": report.results[d]}  # done earlier (reused): its value
            else:
                upstream[d] = futures[d]  # Dask passes the dependency's result when it is done
        futures[job.key] = client.submit(
            _run_one, job.fn, job.args, job.kwargs, key=f"{name}:{job.key}", pure=False, **upstream
        )

    # submit in dependency order (a job after its deps)
    pending = list(todo)
    while pending:
        ready = [j for j in pending if all(d in report.results or d in futures for d in j.deps)]
        if not ready:
            raise ValueError(f"jobs with circular dependencies: {[j.key for j in pending]}")
        for j in ready:
            submit(j)
            pending.remove(j)
    key_of = {f.key: k for k, f in futures.items()}
    total = len(futures)
    seen_running: dict[str, float] = {}
    last_head, last_t = (-1, -1), 0.0
    handed_out: set[str] = set()
    running: list[str] = []
    done = 0
    ac = as_completed(list(futures.values()), with_results=False)
    while not ac.is_empty():
        if interrupted is not None and interrupted.is_set():
            with contextlib.suppress(Exception):  # stop what runs; closing the workers follows
                client.cancel(list(futures.values()), force=True)
            raise KeyboardInterrupt
        batch = ac.next_batch(block=False) or []
        if not batch:
            time.sleep(0.2)
        for fut in batch:
            key = key_of[fut.key]
            done += 1
            if fut.status == "finished":
                doc = fut.result()
                report.results[key], report.wall_s[key] = doc["result"], float(doc["wall_s"])
                report.ran.add(key)
                _write_atomic(_result_path(root, key), {"result": doc["result"], "wall_s": doc["wall_s"]})
            else:
                exc = fut.exception()
                err = f"{type(exc).__name__}: {exc}"
                failed_deps = [d for d in by_key[key].deps if d in futures and futures[d].status != "finished"]
                if failed_deps:  # Dask hands a dependency's error on: this one never ran
                    report.not_run[key] = f"needs {', '.join(failed_deps)}, which failed"
                    continue
                tb = "".join(traceback.format_exception(type(exc), exc, fut.traceback()))
                report.failed[key] = {"identity": by_key[key].identity, "error": err, "traceback": tb[-4000:]}
                say(f"{name}: {key} ({_who(by_key[key].identity)}) failed: {err}")
        now = time.monotonic()
        # what the scheduler has handed to workers (queued there or executing): cheap, each loop
        processing = {k for keys in client.processing().values() for k in keys}
        if not processing and done < total:
            continue  # between a task's end and its result: no line
        # a task handed out or ended, or one handed out but not started when last asked: which are
        # executing (a worker holds more than it runs)
        if processing != handed_out or not running:
            handed_out = processing
            running = [key_of[k] for k in _executing(client, processing) if k in key_of]
            for k in running:
                seen_running.setdefault(k, now)
        head = (done, len(report.failed))
        if head == last_head and now - last_t < max(progress_s, 30.0):
            continue
        slowest = max(running, key=lambda k: now - seen_running[k], default=None)
        line = f"{name}: {done}/{total} done, {len(running)} running" + (
            f" (slowest: {slowest}, {now - seen_running[slowest]:.0f} s)" if slowest else ""
        )
        if report.failed:
            line += f", {len(report.failed)} failed"
        say(line)
        last_head, last_t = head, now
