"""A simulated training study on the twin: the whole protocol, from the study folder to the report.

Simulated participants stand in for people. Each is the twin's novice (:data:`~dvstear.sim.expert.NOVICE`)
with a skill drawn per participant and a learning effect over the trials of a task that AR practice
changes. **These are the model's assumptions, not findings**: the simulated study shows that the
pipeline (recording every trial through the recorder, metrics from the recordings, the statistics,
the report) measures what the twin did, and gives a worked example; what AR does to real novices
is what a real study measures.

The model (:class:`CohortModel`, every number below is one of its fields):

* skill ``z ~ N(0, 1)`` per participant; a participant's untrained level is the novice's with
  speed ``0.6 exp(0.12 z)`` (clipped to 0.35-0.9), tremor ``1.6 mm exp(-0.25 z)``, 4 hesitations,
  3 extra clutch presses and a 20 % chance of dropping each bead;
* learning: after ``e`` trials of a task, each parameter has moved a fraction
  ``g (1 - exp(-e / tau))`` of the way from that level to the expert's (``g`` 0.45, ``tau`` 3
  trials); an AR practice trial counts as ``ar_boost`` (1.6) trials, a trial without AR as one;
  each trial's speed varies by 5 % (lognormal) around its level, and its hesitations and extra
  clutch presses are Poisson counts around their learned levels;
* NASA-TLX: each subscale ``50 - 8 z - 25 p + N(0, 8)`` (``p`` the participant's learning at
  the end of the task), the AR group's frustration 5 points lower; the pairwise comparisons
  pick by a fixed order of importance (mental, effort, temporal, performance, frustration,
  physical) with noise;
* pick-and-place success per post: what the twin's participant did (a dropped bead misses its post),
  entered as a coordinator would.

Each trial runs on the same twin robot and setup (the study's seed), in simulated time, with its
own performance (:attr:`~dvstear.sim.expert.Performer.variant`); so the same seed gives the same
study. A simulated participant does not look at the screen, so AR trials are logged as AR trials
and their effect comes from the model; the ghosts are not drawn (``dvstear study next`` draws them).
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dvstear.parallel import ExecutorConfig
from dvstear.sim.expert import EXPERT, NOVICE, Performer
from dvstear.study.folder import Study, StudyError
from dvstear.study.protocol import PAPER_PROTOCOL, Step
from dvstear.study.tlx import PAIRS, SUBSCALES

log = logging.getLogger(__name__)

__all__ = [
    "QUICK_PROTOCOL",
    "CohortModel",
    "SimulationConfig",
    "enter_twin_success",
    "performer_for",
    "simulate_study",
    "simulated_answers",
    "simulated_participant",
    "simulated_tlx",
    "twin_participant",
]

#: ``--quick``: one task, one practice and one evaluation trial (for tests and a first look)
QUICK_PROTOCOL: dict[str, Any] = {
    "name": "quick simulated study (one practice, one evaluation trial)",
    "groups": ["AR", "NoAR"],
    "familiarisation": {"task": "peg-transfer", "sessions": 0},
    "tasks": [
        {
            "task": "wire-chaser",
            "phases": [
                {"name": "practice", "trials": 1, "ar": ["AR"]},
                {"name": "break", "minutes": 5},
                {"name": "evaluation", "trials": 1, "ar": []},
                {"name": "nasa-tlx"},
            ],
        }
    ],
}

if TYPE_CHECKING:
    from dvstear.study.runner import TrialResult


@dataclass(frozen=True)
class CohortModel:
    """The simulated participants (module docstring): assumptions of the simulation, stated."""

    # the untrained level of an average participant: the twin's novice
    speed: float = NOVICE.speed
    speed_per_skill: float = 0.12
    speed_range: tuple[float, float] = (0.35, 0.9)
    tremor_m: float = NOVICE.tremor_m
    tremor_per_skill: float = -0.25
    hesitations: int = NOVICE.hesitations
    extra_clutches: int = NOVICE.extra_clutches
    drop_probability: float = NOVICE.drop_probability
    learning_gain: float = 0.45
    learning_trials: float = 3.0
    ar_boost: float = 1.6
    trial_speed_sd: float = 0.05
    tlx_sd: float = 8.0

    def learned(self, experience: float) -> float:
        """The fraction of the way to the expert after ``experience`` (effective) trials."""
        return self.learning_gain * (1.0 - float(np.exp(-experience / self.learning_trials)))


def _ints(*parts: object) -> list[int]:
    h = hashlib.sha256(repr(parts).encode()).digest()
    return [int.from_bytes(h[i : i + 4], "little") for i in range(0, 16, 4)]


def skill_of(seed: int, participant: str) -> float:
    return float(np.random.default_rng(_ints("skill", seed, participant)).normal())


def performer_for(model: CohortModel, skill: float, experience: float, variant: int, trial_rng: Any) -> Performer:
    """The participant of ``skill`` after ``experience`` effective trials of the task."""
    lo, hi = model.speed_range
    speed0 = float(np.clip(model.speed * np.exp(model.speed_per_skill * skill), lo, hi))
    tremor0 = model.tremor_m * float(np.exp(model.tremor_per_skill * skill))
    p = model.learned(experience)

    def toward(a: float, b: float) -> float:
        return a + p * (b - a)

    speed = toward(speed0, EXPERT.speed) * float(np.exp(trial_rng.normal(0.0, model.trial_speed_sd)))
    return Performer(
        "novice",
        speed=float(np.clip(speed, 0.3, 1.0)),
        tremor_m=toward(tremor0, EXPERT.tremor_m),
        # counts drawn per trial around the learned level (Poisson): a rounded level would give
        # every participant of a group the same count
        hesitations=int(trial_rng.poisson(toward(model.hesitations, EXPERT.hesitations))),
        extra_clutches=int(trial_rng.poisson(toward(model.extra_clutches, EXPERT.extra_clutches))),
        drop_probability=toward(model.drop_probability, EXPERT.drop_probability),
        variant=variant,
    )


def simulated_tlx(
    model: CohortModel, skill: float, learned: float, ar_group: bool, rng: Any
) -> tuple[dict[str, float], list[str]]:
    """Ratings and the 15 pairwise choices of a simulated participant (module docstring)."""
    ratings = {}
    for s in SUBSCALES:
        v = 50.0 - 8.0 * skill - 25.0 * learned + rng.normal(0.0, model.tlx_sd)
        if s == "frustration" and ar_group:
            v -= 5.0
        ratings[s] = float(np.clip(round(v), 0.0, 100.0))
    order = {"mental": 5, "effort": 4, "temporal": 3, "performance": 2, "frustration": 1, "physical": 0}
    choices = [a if order[a] + rng.normal(0.0, 1.5) >= order[b] + rng.normal(0.0, 1.5) else b for a, b in PAIRS]
    return ratings, choices


@dataclass
class SimulationConfig:
    participants: int = 24
    quick: bool = False
    seed: int = 0
    errors: str = "realistic"
    setup: str = "A"
    #: the twin's kinematics rate in the trials (the collision sensor stays 100 Hz)
    robot_rate_hz: float = 50.0
    resolution: tuple[int, int] = (640, 360)
    model: CohortModel = dataclasses.field(default_factory=CohortModel)
    rig: Path | None = None


def _twin_sources(cfg: SimulationConfig, task: str, performer: Performer) -> Any:
    from dvstear.backends import SourceConfig, open_sources

    w, h = cfg.resolution
    sc = SourceConfig(
        task=task,
        setup=cfg.setup,
        seed=cfg.seed,
        errors=cfg.errors,
        resolution=(w, h),
        robot_rate_hz=cfg.robot_rate_hz,
        twin_overrides={"performer": performer, "robot_seed": cfg.seed},
    )
    return open_sources("sim", sc)


def _record_demonstration(study: Study, cfg: SimulationConfig, task: str, rig: Any) -> Path:
    from dvstear.recording.session import RecordingSession
    from dvstear.study.runner import calibrate_with

    path = study.path / "demonstrations" / task
    if not path.exists():
        with _twin_sources(cfg, task, EXPERT) as src:
            cal, T_right = calibrate_with(rig)(src)
            RecordingSession(
                src,
                cal,
                path,
                duration_s=600.0,
                c_T_ck_right=T_right,
                pedal_control="camera",
                extra_metadata={"study_demonstration": True, "performer": "expert"},
            ).run()
    return study.set_demonstration(task, path / f"{path.name}.mcap")


def experience_of(study: Study, pid: str, task: str, model: CohortModel) -> float:
    """The effective trials of ``task`` that ``pid`` has done (from the study's log): an AR trial
    counts ``model.ar_boost``, another one."""
    done = [t for t in study.trials(pid) if t.status == "done" and t.step.split("/")[0] == task]
    return float(sum(model.ar_boost if t.ar else 1.0 for t in done))


def simulated_participant(
    study: Study, pid: str, step: Step, attempt: int, model: CohortModel | None = None
) -> Performer:
    """The twin's stand-in for ``pid`` at ``step``: the study seed's skill of ``pid`` and what the log
    says ``pid`` has practised (so ``study next`` and ``study simulate`` give the same participant)."""
    m = model or CohortModel()
    rng = np.random.default_rng(_ints("trial", study.seed, pid, step.key, attempt))
    variant = int.from_bytes(hashlib.sha256(repr((pid, step.key, attempt)).encode()).digest()[:4], "little") or 1
    return performer_for(m, skill_of(study.seed, pid), experience_of(study, pid, step.task, m), variant, rng)


def twin_participant(study: Study, participant: str, step: Step, attempt: int) -> dict[str, Any]:
    """On the twin, the simulated participant who stands in for ``participant`` at this step (the
    study's robot, the participant's skill and practice): the twin's overrides."""
    performer = simulated_participant(study, participant, step, attempt)
    return {"performer": performer, "robot_seed": study.seed}


def simulated_answers(
    study: Study, pid: str, task: str, model: CohortModel | None = None
) -> tuple[dict[str, float], list[str]]:
    """The simulated participant's NASA-TLX for ``task`` (after its trials)."""
    m = model or CohortModel()
    rng = np.random.default_rng(_ints("tlx", study.seed, pid, task))
    learned = m.learned(experience_of(study, pid, task, m))
    return simulated_tlx(m, skill_of(study.seed, pid), learned, step_ar_group(study, pid), rng)


def _participant(
    study: Study, cfg: SimulationConfig, pid: str, rig: Any, say: Callable[[str], None], trials: int | None = None
) -> None:
    """``pid``'s session from its next step to its end (or ``trials`` trials on)."""
    from dvstear.study.runner import TrialOptions, calibrate_with, run_break, run_trial

    done = 0
    while (nxt := study.next_step(pid)) is not None and (trials is None or done < trials):
        step, attempt = nxt
        if step.kind == "break":
            run_break(study, pid, wait=False)
            continue
        if step.kind == "questionnaire":
            ratings, choices = simulated_answers(study, pid, step.task, cfg.model)
            study.record_tlx(pid, step.task, ratings, choices)
            continue
        performer = simulated_participant(study, pid, step, attempt, cfg.model)
        t0 = time.monotonic()
        with _twin_sources(cfg, step.task, performer) as src:
            opts = TrialOptions(
                show_ar=None,
                extra_metadata={
                    "simulated_participant": {
                        "skill": skill_of(study.seed, pid),
                        "performer": dataclasses.asdict(performer),
                    }
                },
            )
            # the twin's truth as the rig (unless a calibrated one was given): said in each recording
            oracle = cfg.rig is None
            res = run_trial(study, pid, src, calibrate_with(rig), opts, rig=rig, oracle=oracle)
            outcome = src.twin.run.outcome if src.twin is not None else {}
        enter_twin_success(study, pid, res, outcome)
        done += 1
        ar = " (AR)" if step.ar else ""
        say(f"{pid} {step.key}{ar}: {res.duration_s:.1f} s recorded in {time.monotonic() - t0:.0f} s")


def enter_twin_success(study: Study, pid: str, result: TrialResult, outcome: dict[str, Any]) -> bool:
    """A trial on the twin that ended as scripted: the per-post success the coordinator would enter
    (a dropped bead misses its post), from the twin's script ``outcome``. Returns whether it was
    entered: not for an interrupted trial (what happened is the coordinator's to judge) nor for a
    task without posts. The one rule for the command line, the app and the simulated study."""
    posts = outcome.get("success")
    if result.status != "done" or not isinstance(posts, dict):
        return False
    study.record_success(pid, result.name, {str(k): bool(v) for k, v in posts.items()})
    return True


def step_ar_group(study: Study, pid: str) -> bool:
    """Whether ``pid``'s schedule shows AR anywhere (the AR group)."""
    return any(s.ar for s in study.schedule(pid))


def simulate_study(
    out: str | Path,
    cfg: SimulationConfig | None = None,
    say: Callable[[str], None] = print,
    executor: ExecutorConfig | None = None,
) -> dict[str, Any]:
    """Create the study in ``out`` (or continue the one there), run every participant's session on
    the twin (one task per participant on a Dask cluster: :mod:`dvstear.parallel`), then the table,
    statistics and report (``out/report/report.html``). Returns a summary (paths, counts)."""
    c = cfg or SimulationConfig()
    root = Path(out)
    if (root / "study.yaml").exists():
        study = Study(root)  # a simulation that was stopped: it goes on where it stood
        say(f"continuing the study in {root}")
    else:
        if c.participants < 2:
            raise StudyError("a simulated study needs at least 2 participants")
        rng = np.random.default_rng(_ints("roster", c.seed))
        width = max(2, len(str(c.participants)))
        people = [
            {
                "participant": f"P{i:0{width}d}",
                "handedness": "left" if rng.random() < 0.1 else "right",
                "age": str(int(rng.integers(20, 36))),
                "simulated": "yes",
            }
            for i in range(1, c.participants + 1)
        ]
        protocol = QUICK_PROTOCOL if c.quick else PAPER_PROTOCOL
        study = Study.create(root, people, protocol, seed=c.seed, stratify="handedness")
        study.log("simulation", "", config={**dataclasses.asdict(c), "rig": str(c.rig) if c.rig else None})
    rig = _study_rig(study, c)
    say(f"rig: {rig.path}")
    for task in {t["task"] for t in study.protocol.tasks}:
        if study.demonstration(task) is None:
            say(f"recording the expert's demonstration of {task}")
            _record_demonstration(study, c, task, rig)
    todo = [p for p in study.participants if study.next_step(p) is not None]
    if todo:
        # participants are independent: one task each on the cluster, whole sessions into the same
        # folder (the log's lines are appended whole, O_APPEND; every trial's recording has its own
        # name); a participant stopped half way goes on from its next step when run again
        from dvstear.parallel import Job, run_jobs

        jobs = [
            Job(
                f"participant/{pid}",
                _participant_in_worker,
                (str(study.path), c, pid, str(rig.path)),
                identity={"participant": pid, "seed": c.seed},
            )
            for pid in todo
        ]
        report = run_jobs(jobs, root, executor, say, name="study")
        for key in sorted(report.ran):
            for line in report.results[key]:
                say(line)
        report.raise_for_failures()
    return finish_study(Study(study.path), say)


def _participant_in_worker(path: str, cfg: SimulationConfig, pid: str, rig_path: str) -> list[str]:
    from dvstear.calibration.rig import Rig

    lines: list[str] = []
    _participant(Study(path), cfg, pid, Rig(rig_path), lines.append)
    return lines


def _study_rig(study: Study, cfg: SimulationConfig) -> Any:
    """The rig the trials use: ``cfg.rig`` (calibrated, e.g. by ``dvstear calibrate twin``), else the
    twin's true calibration written once into ``study/rig`` (marked so in its files and in every
    trial: a study's metrics do not measure calibration)."""
    from dvstear.calibration.rig import Rig
    from dvstear.sim.oracle import write_truth_rig

    if cfg.rig is not None:
        return Rig(cfg.rig)
    path = study.path / "rig"
    if not (path / "stereo.yaml").exists():  # written last by write_truth_rig: a rig cut short is written again
        with _twin_sources(cfg, study.protocol.tasks[0]["task"], EXPERT) as src:
            assert src.twin is not None
            write_truth_rig(src.twin, path)
    return Rig(path)


def finish_study(study: Study, say: Callable[[str], None] = print) -> dict[str, Any]:
    """The per-trial table (CSV and Parquet), the per-participant metrics, the statistics and the report."""
    from dvstear.study.report import write_report
    from dvstear.study.stats import study_stats
    from dvstear.study.table import read_metrics
    from dvstear.study.tables import participant_rows, trial_rows, write_csv, write_parquet

    def progress(k: int, n: int) -> None:
        if k % max(1, n // 10) == 0:
            say(f"reading the recordings: {k} of {n}")

    rows = trial_rows(study, progress=progress)
    trials = write_csv(rows, study.path / "trials.csv")
    write_parquet(rows, trials.with_suffix(".parquet"))
    metrics = write_csv(participant_rows(study, rows, "evaluation"), study.path / "metrics.csv")
    table = read_metrics(metrics)
    groups = list(study.protocol.groups)
    usable = {m: v for m, v in table.metrics.items() if _enough(v, table.groups, groups)}
    left_out = sorted(set(table.metrics) - set(usable))
    table = dataclasses.replace(table, metrics=usable)
    doc = study_stats(groups, table.groups, table.metrics, None, "f", 0.05)
    import json

    (study.path / "stats.json").write_text(json.dumps(doc, indent=1, sort_keys=True))
    sim = next((e.get("config") for e in study.events() if e["event"] == "simulation"), None)
    notes = []
    if sim is not None:
        notes.append(
            "Simulated participants on the twin (dvstear.study.simulate): a skill per participant and a learning "
            "effect that AR practice raises are the simulation's assumptions, not findings; the figures show that "
            "the pipeline measures what the twin did."
        )
        cal = f"the rig {sim['rig']}" if sim.get("rig") else "the twin's truth (oracle)"
        notes.append(
            f"Calibration: {cal}; error profile {sim.get('errors')}, the twin's kinematics at "
            f"{sim.get('robot_rate_hz')} Hz."
        )
    if left_out:
        notes.append(
            "Not compared (fewer than two values in a group, or the same value for everyone): " + ", ".join(left_out)
        )
    report = write_report(
        table,
        groups,
        doc,
        study.path / "report",
        title="Simulated training study (twin)" if sim is not None else f"Training study: {study.protocol.name}",
        tlx=study.tlx_records(),
        notes=notes,
    )
    say(f"wrote {trials}, {metrics}, {study.path / 'stats.json'}, {report}")
    return {
        "study": str(study.path),
        "trials": str(trials),
        "metrics": str(metrics),
        "stats": str(study.path / "stats.json"),
        "report": str(report),
        "trial_count": len(rows),
        "participants": len(study.participants),
    }


def _enough(values: Any, groups_of: Any, groups: list[str]) -> bool:
    """A metric the statistics can compare: two values in each group, not all equal."""
    vals = np.asarray(values, dtype=float)
    g = np.asarray(groups_of)
    ok = [vals[(g == name) & np.isfinite(vals)] for name in groups]
    return all(v.size >= 2 for v in ok) and float(np.nanstd(np.concatenate(ok))) > 0.0
