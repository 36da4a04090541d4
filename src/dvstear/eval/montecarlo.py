"""The accuracy over many robots (``eval montecarlo``) and the error budget (``eval sources``).

Each robot (a seed: its own errors, calibration session, touches and expert recording) is one task,
each of its novice setups another that replays its recording; all of them run on a Dask cluster
(:mod:`dvstear.parallel`: a LocalCluster by default, ``--scheduler`` for a lab's). Every task is
seeded by what it is (the robot, the setup), never by the order it ran in, so a run on one worker,
on two, or on a cluster gives the same figures to the last digit.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dvstear.calibration.correction_model import CORRECTION_MODELS
from dvstear.calibration.rig import Rig
from dvstear.eval.ghost_eval import GhostEvalConfig, eval_ghost
from dvstear.parallel import ExecutorConfig, Job, run_jobs

__all__ = [
    "EVALUATION_SEED_BASE",
    "MC_MODELS",
    "TUNING_SEEDS",
    "WORKING_ARM",
    "evaluation_seeds",
    "robot_jobs",
    "run_montecarlo",
    "run_source_ablation",
]


#: the corrections a Monte Carlo run compares: the rig's own choice per PSM (by the touches' held-out
#: error: what a recording uses), the paper's rigid one and the pose-dependent one
MC_MODELS = ("rig", *CORRECTION_MODELS)


def robot_session(out: str, seed: int, errors: str, quick: bool) -> dict[str, str]:
    """One robot's calibration session and expert recording (the quick or the demo's protocol), in
    ``out``: what its setups' runs share. A task of its own (``seed<N>/robot``)."""
    import shutil

    from dvstear.eval.end_to_end import DemoConfig, _record

    path = Path(out)
    if path.exists():  # a task run again (its worker died, a run resumed) starts from nothing
        shutil.rmtree(path)
    path.mkdir(parents=True)
    demo = DemoConfig.protocol(path, quick, seed=seed, errors=errors)
    rig = Rig(path / "rig")
    demo.calibrate(rig)
    bag = path / "expert"
    _record(demo, rig, bag, lambda _m: None)
    return {"rig": str(rig.path), "recording": str(bag)}


def setup_runs(
    seed: int,
    setup: str,
    errors: str,
    quick: bool,
    models: tuple[str, ...],
    upstream: dict[str, dict[str, str]],
) -> list[dict[str, Any]]:
    """The robot's expert recording replayed over ``setup`` (a novice session, seeded by the robot:
    ``seed + 1``) with each correction; one row per correction. A task (``seed<N>/<setup>``)."""
    (session,) = upstream.values()
    rig, bag = Rig(session["rig"]), Path(session["recording"])
    rows: list[dict[str, Any]] = []
    for model in models:
        g = eval_ghost(
            rig,
            bag,
            GhostEvalConfig(
                setup=setup, seed=seed + 1, errors=errors, correction=None if model == "rig" else model, quick=quick
            ),
        )
        row = {
            "seed": seed,
            "setup": setup,
            "errors": errors,
            "correction": model,
            "used": g["correction"],
            "ecm_rotation_deg": g["ecm_rotation_deg"],
        }
        for psm, v in g["tip_error_mm"].items():
            row[f"{psm}_mean"], row[f"{psm}_p95"] = v["mean"], v["p95"]
        row["mean"] = g["tip_error_mm_pooled"]["mean"]
        row["p95"] = g["tip_error_mm_pooled"]["p95"]
        rows.append(row)
    return rows


def robot_jobs(
    out: Path, prefix: str, seed: int, setups: tuple[str, ...], errors: str, quick: bool, models: tuple[str, ...]
) -> list[Job]:
    """A robot's session, then one task per setup that replays its recording (the robot's calibration
    and recording shared by its setups)."""
    session = Job(
        f"{prefix}/robot",
        robot_session,
        (str(out / prefix), seed, errors, quick),
        identity={"robot": seed, "errors": errors, "step": "calibration and recording"},
    )
    runs = [
        Job(
            f"{prefix}/{setup}",
            setup_runs,
            (seed, setup, errors, quick, models),
            deps=(session.key,),
            identity={"robot": seed, "setup": setup, "errors": errors, "novice_seed": seed + 1},
        )
        for setup in setups
    ]
    return [session, *runs]


def _rows(results: dict[str, Any], prefix: str, setups: tuple[str, ...]) -> list[dict[str, Any]]:
    return [row for setup in setups for row in results.get(f"{prefix}/{setup}", [])]


#: the robot seeds anything was ever chosen on: the priors and bounds of the pose correction, the
#: touch count (:data:`~dvstear.calibration.kinematic_correction.API_TOUCHES`), the outlier rule, the
#: tests' bounds and the Monte Carlo of earlier issues used robots 0 to 9. An accuracy figure is
#: measured on other robots: :data:`EVALUATION_SEED_BASE` and up.
TUNING_SEEDS = tuple(range(10))
EVALUATION_SEED_BASE = 1000
#: the arm that does the task (the wire chaser is PSM1's; PSM3 waits): the headline's
WORKING_ARM = "PSM1"


def evaluation_seeds(robots: int, first: int = EVALUATION_SEED_BASE) -> tuple[int, ...]:
    """``robots`` robot seeds from ``first``, refused where they meet :data:`TUNING_SEEDS`."""
    seeds = tuple(range(first, first + robots))
    clash = sorted(set(seeds) & set(TUNING_SEEDS))
    if clash:
        raise ValueError(
            f"robot seeds {clash} were used to choose the method's priors and thresholds: an accuracy "
            f"figure on them flatters the method (start at {EVALUATION_SEED_BASE})"
        )
    return seeds


def _stats_of(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    return {
        "mean": float(v.mean()),
        "std": float(v.std()),
        "min": float(v.min()),
        "median": float(np.median(v)),
        "max": float(v.max()),
        "p90": float(np.percentile(v, 90)),
        "n": int(v.size),
    }


def _summary(rows: list[dict[str, Any]], models: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for model in models:
        sel = [r for r in rows if r["correction"] == model]
        if not sel:
            continue
        out[model] = {
            "mean_of_means": float(np.mean([r["mean"] for r in sel])),
            "std_of_means": float(np.std([r["mean"] for r in sel])),
            "min_mean": float(np.min([r["mean"] for r in sel])),
            "max_mean": float(np.max([r["mean"] for r in sel])),
            "mean_p95": float(np.mean([r["p95"] for r in sel])),
            "max_p95": float(np.max([r["p95"] for r in sel])),
            "runs": len(sel),
        }
        # per PSM, over robots: each robot's mean over its setups (the setups share its rig and
        # recording, so a robot is one sample, not one per setup)
        per_psm: dict[str, Any] = {}
        psms = sorted({k[: -len("_mean")] for r in sel for k in r if k.endswith("_mean") and k != "mean"})
        for psm in psms:
            robots = sorted({r["seed"] for r in sel})
            means = [float(np.mean([r[f"{psm}_mean"] for r in sel if r["seed"] == s])) for s in robots]
            p95s = [float(np.mean([r[f"{psm}_p95"] for r in sel if r["seed"] == s])) for s in robots]
            per_psm[psm] = {"mean_over_robots": _stats_of(means), "p95_over_robots": _stats_of(p95s)}
        out[model]["per_psm"] = per_psm
    if "rigid" in models:
        rigid = {(r["seed"], r["setup"], r["errors"]): r for r in rows if r["correction"] == "rigid"}
        for model in models:
            if model == "rigid" or model not in out:
                continue
            mine = [r for r in rows if r["correction"] == model]
            ratios = [r["mean"] / rigid[(r["seed"], r["setup"], r["errors"])]["mean"] for r in mine]
            out[model]["ratio_to_rigid"] = {
                "mean": float(np.mean(ratios)),
                "max": float(np.max(ratios)),
                "runs_below_half": int(sum(v < 0.5 for v in ratios)),
                "runs_worse_than_rigid": int(sum(v > 1.0 for v in ratios)),
            }
            key = f"{WORKING_ARM}_mean"
            arm = [r[key] / rigid[(r["seed"], r["setup"], r["errors"])][key] for r in mine if key in r]
            if arm:
                out[model]["working_arm_ratio_to_rigid"] = {
                    "arm": WORKING_ARM,
                    "mean": float(np.mean(arm)),
                    "median": float(np.median(arm)),
                    "runs_worse_than_rigid": int(sum(v > 1.0 for v in arm)),
                }
    return out


def run_montecarlo(
    out: Path,
    seeds: tuple[int, ...],
    setups: tuple[str, ...] = ("B", "C"),
    errors: str = "realistic",
    quick: bool = True,
    progress: Callable[[str], None] | None = None,
    models: tuple[str, ...] = MC_MODELS,
    executor: ExecutorConfig | None = None,
) -> dict[str, Any]:
    """Per robot seed (a robot with its own calibration session, touches and expert recording):
    calibrate, record, and replay over each setup (a novice session each) with each correction;
    the ghost tip errors per PSM with their spread over robots. The headline is the working arm's
    (:data:`WORKING_ARM`); ``tuning_seeds`` in the result names the seeds kept out.

    The robots and their setups are tasks on a Dask cluster (:mod:`dvstear.parallel`); the figures
    do not depend on where or in which order they ran (``execution`` says where, and how long)."""
    say = progress or (lambda _m: None)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [j for seed in seeds for j in robot_jobs(out, f"seed{seed}", seed, setups, errors, quick, models)]
    report = run_jobs(jobs, out, executor, say, name="montecarlo")
    report.raise_for_failures()
    rows = [row for seed in seeds for row in _rows(report.results, f"seed{seed}", setups)]
    summary = _summary(rows, models)
    headline = {
        model: summary[model]["per_psm"].get(WORKING_ARM, {}).get("mean_over_robots")
        for model in summary
        if "per_psm" in summary[model]
    }
    doc = {
        "errors": errors,
        "endoscope_moved": True,
        "quick": quick,
        "seeds": list(seeds),
        "tuning_seeds": list(TUNING_SEEDS),
        "tuning_seeds_used": sorted(set(seeds) & set(TUNING_SEEDS)),
        "setups": list(setups),
        "working_arm": WORKING_ARM,
        "headline": headline,
        "runs": rows,
        "summary": summary,
        "execution": report.to_dict(),
    }
    (out / "montecarlo.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")
    return doc


def run_source_ablation(
    out: Path,
    seed: int = 0,
    setups: tuple[str, ...] = ("B",),
    mode: str = "only",
    sources: tuple[str, ...] | None = None,
    quick: bool = True,
    progress: Callable[[str], None] | None = None,
    models: tuple[str, ...] = MC_MODELS,
    executor: ExecutorConfig | None = None,
) -> dict[str, Any]:
    """The error budget: the whole pipeline (calibration, recording, ghosts) on one robot with each
    error source of the realistic profile alone (``mode="only"``) or each one removed
    (``"without"``), beside the full profile; the robot's draw is the same throughout
    (:meth:`ErrorModel.ablated`). Each profile's session and setups are tasks on the cluster."""
    from dvstear.sim.errors import SOURCES

    if mode not in ("only", "without"):
        raise ValueError(f"mode must be only or without, not {mode!r}")
    say = progress or (lambda _m: None)
    out.mkdir(parents=True, exist_ok=True)
    names = list(sources or SOURCES)
    profiles = ["realistic", *(f"{mode}:{n}" for n in names)]
    jobs = [
        j
        for profile in profiles
        for j in robot_jobs(out, profile.replace(":", "-"), seed, setups, profile, quick, models)
    ]
    report = run_jobs(jobs, out, executor, say, name="sources")
    report.raise_for_failures()
    table: dict[str, Any] = {}
    rows: list[dict[str, Any]] = []
    for profile in profiles:
        got = _rows(report.results, profile.replace(":", "-"), setups)
        rows += got
        table[profile] = _summary(got, models)
    doc = {
        "mode": mode,
        "seed": seed,
        "setups": list(setups),
        "quick": quick,
        "profiles": table,
        "runs": rows,
        "execution": report.to_dict(),
    }
    (out / f"sources_{mode}.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")
    return doc
