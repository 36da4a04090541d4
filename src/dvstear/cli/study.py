"""``dvstear study``: the training study's statistics (the paper's user study)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from dvstear.cli.common import (
    UsageError,
    add_errors_option,
    add_executor_options,
    add_source_options,
    executor_config,
    print_json,
    source_config,
)
from dvstear.yamlfile import safe_load


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "study",
        help="the training study: study folder, trial metrics, NASA-TLX, statistics and report (AR vs No AR)",
        description="The paper's user study: a study folder (protocol, balanced groups, each participant's schedule), "
        "the coordinator's entries (NASA-TLX, per-post success), the trials' metrics from their recordings, and the "
        "analysis: per metric Shapiro-Wilk per group, then a variance test and Student's or Welch's t-test, or the "
        "Wilcoxon rank-sum test, with effect sizes and confidence intervals; box plots in an HTML report.",
    )
    ssub = parser.add_subparsers(
        dest="study_command",
        required=True,
        metavar="{init,status,next,demo,tlx,success,table,stats,report,simulate}",
    )
    init = ssub.add_parser(
        "init",
        help="create a study folder: protocol, participants assigned to groups (seeded, balanced)",
        description="Creates DIR with the protocol (the paper's by default), participants.csv with each "
        "participant's group (balanced random assignment with --seed; --stratify FIELD balances within each value "
        "of a roster column, e.g. handedness), an append-only log and the trials/ folder. Never overwrites a study.",
    )
    init.add_argument("dir", type=Path)
    who = init.add_mutually_exclusive_group(required=True)
    who.add_argument("--participants", type=int, help="this many participants, P01, P02, ...")
    who.add_argument("--roster", type=Path, help="CSV with a participant column and demographic fields")
    init.add_argument("--protocol", type=Path, help="protocol YAML (default: the paper's)")
    init.add_argument("--seed", type=int, default=0)
    init.add_argument("--stratify", help="a roster column to balance the groups within (e.g. handedness)")
    init.set_defaults(func=run_init)
    status = ssub.add_parser("status", help="where each participant stands, and the trials recorded")
    status.add_argument("dir", type=Path)
    status.add_argument("--participant", help="one participant: the whole schedule")
    status.add_argument("--json", action="store_true")
    status.set_defaults(func=run_status)
    nx = ssub.add_parser(
        "next",
        help="run a participant's next step: a recorded trial (AR by group and phase), a break, the NASA-TLX",
        description="Tells what comes next for the participant and runs it. A trial is recorded into the study "
        "folder through the recorder (start and end by quick taps of the camera pedal), with the expert's "
        "demonstration playing as ghosts when the participant's group sees AR in this phase (`study demo` sets "
        "the demonstration); a break waits its minutes with a countdown; the questionnaire asks the NASA-TLX "
        "(on a terminal; else use `study tlx`). With --source sim the twin's novice, with the participant's "
        "simulated skill and practice, stands in for the participant (on the study's robot: the study's seed).",
    )
    nx.add_argument("dir", type=Path)
    nx.add_argument("--participant", required=True)
    add_source_options(nx, resolution="960x540")
    # no default robot: a coordinator's `study next` must never fall back to the twin (whose
    # simulated participant would answer the NASA-TLX for a real one)
    nx.set_defaults(source=None)
    nx.add_argument("--rig", type=Path, help="the rig folder (cameras, hand-eye, API correction)")
    nx.add_argument("--oracle", action="store_true", help="twin only: the twin's true calibration (marked)")
    nx.add_argument(
        "--show-ar",
        default="source",
        help="where an AR trial's ghosts go: source (the console's AR image topics; with the twin: nowhere "
        "unless --window), window, none, or an MP4 path prefix",
    )
    nx.add_argument("--window", action="store_true", help="show an AR trial's ghosts in a window")
    nx.add_argument("--speed", type=float, default=1.0, help="the ghosts' playback speed (0.25 to 2)")
    nx.add_argument("--max-duration", type=float, default=900.0, help="the longest a trial may run (s)")
    nx.add_argument("--no-wait", action="store_true", help="a break is logged at once (not waited)")
    nx.add_argument("--video", action="store_true", help="record the trial's stereo video too")
    nx.set_defaults(func=run_next)
    dm = ssub.add_parser("demo", help="set the expert's demonstration of a task that the AR trials play")
    dm.add_argument("dir", type=Path)
    dm.add_argument("task")
    dm.add_argument("recording", type=Path)
    dm.set_defaults(func=run_demo)
    sm = ssub.add_parser(
        "simulate",
        help="a whole study on the twin: simulated novices, every trial recorded, the table, statistics, report",
        description="Creates the study in --out (or continues one that was stopped), records the expert's "
        "demonstration of each task, runs every participant's session on the twin (simulated novices: a skill "
        "per participant and a learning effect that AR practice raises: the simulation's assumptions, stated in "
        "dvstear.study.simulate), then writes trials.csv/.parquet, metrics.csv, stats.json and report/. "
        "The same --seed gives the same table.",
    )
    sm.add_argument("--out", type=Path, required=True)
    sm.add_argument("--participants", type=int, help="default 24 (the paper's), 4 with --quick")
    sm.add_argument("--quick", action="store_true", help="one task, one practice and one evaluation trial")
    sm.add_argument("--seed", type=int, default=0)
    sm.add_argument("--rig", type=Path, help="a calibrated rig (default: the twin's truth, marked as such)")
    sm.add_argument("--rate", type=float, help="the twin's kinematics rate, Hz (default 50; 25 with --quick)")
    add_errors_option(sm)
    add_executor_options(sm)
    sm.add_argument("--json", action="store_true")
    sm.set_defaults(func=run_simulate)
    tl = ssub.add_parser(
        "tlx",
        help="enter a participant's NASA-TLX for a task (raw and weighted)",
        description="The six ratings (0-100) and, for the weighted score, the 15 pairwise choices in the form's "
        "order (mental/physical, mental/temporal, ..., effort/frustration): the subscale chosen in each pair.",
    )
    tl.add_argument("dir", type=Path)
    tl.add_argument("--participant", required=True)
    tl.add_argument("--task", required=True)
    tl.add_argument("--ratings", required=True, help="mental=70,physical=20,temporal=50,performance=30,effort=60,...")
    tl.add_argument("--choices", help="15 subscale names, comma-separated, one per pair in the form's order")
    tl.set_defaults(func=run_tlx)
    sc = ssub.add_parser("success", help="enter the per-post success of a pick-and-place trial")
    sc.add_argument("dir", type=Path)
    sc.add_argument("--participant", required=True)
    sc.add_argument("--trial", required=True, help="the trial's recording name (see `study status`)")
    sc.add_argument("--posts", required=True, help="F1=1,F2=0,...,B4=1 (one attempt per post)")
    sc.set_defaults(func=run_success)
    tb = ssub.add_parser(
        "table",
        help="the per-trial table from the recordings, and the per-participant metrics for `study stats`",
        description="Computes every trial's metrics from its recording (duration from the marks, collisions from "
        "the sensor with its gaps excluded, hand use, clutch presses; the coordinator's per-post success) into "
        "trials.csv (one row per trial attempt, with its recording), and per participant the mean over the "
        "finished trials of --phase, with the NASA-TLX scores, into metrics.csv.",
    )
    tb.add_argument("dir", type=Path)
    tb.add_argument("--phase", default="evaluation", help="the phase the participant table averages")
    tb.add_argument("--trials", type=Path, help="default: DIR/trials.csv")
    tb.add_argument("--participants-out", type=Path, help="default: DIR/metrics.csv")
    tb.set_defaults(func=run_table)
    st = ssub.add_parser(
        "stats",
        help="compare two groups on every metric of a per-participant CSV",
        description="Input: one row per participant with columns participant, group, then one column per metric "
        "(an empty cell is a missing value: left out of that metric and counted). Each metric: group means and SDs, "
        "Shapiro-Wilk per group at --alpha; both normal: the F-test of variances (MATLAB's vartest2, as the paper; "
        "--variance-test levene for Levene's), then Student's or Welch's t-test; else the rank-sum test.",
    )
    _analysis_options(st)
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=run_stats)
    rp = ssub.add_parser(
        "report",
        help="HTML report: a box plot per metric with every participant and the test's p-value, the table",
        description="The statistics of `study stats` as the paper's Figures 8 and 9 (box plots, points, p-values), "
        "a table with the tests and effect sizes, HTML in --out with the CSV behind every figure.",
    )
    _analysis_options(rp)
    rp.add_argument("--out", type=Path, default=Path("out/study-report"))
    rp.add_argument("--title", default="Training study: AR against No AR")
    rp.add_argument("--study", type=Path, help="the study folder: adds its NASA-TLX panels")
    rp.set_defaults(func=run_report)


def _analysis_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--metrics", type=Path, required=True, help="CSV: participant,group,<metric>,...")
    p.add_argument("--groups", help="the two groups to compare, e.g. AR,NoAR (default: the two in the file)")
    p.add_argument(
        "--composite",
        help="metrics of the composite z-score, comma-separated; -name for one where higher is better",
    )
    p.add_argument("--variance-test", choices=["f", "levene"], default="f")
    p.add_argument("--alpha", type=float, default=0.05)


def run_init(args: argparse.Namespace) -> int:
    import csv

    import yaml

    from dvstear.study.folder import Study

    if args.roster:
        if not args.roster.is_file():
            raise UsageError(f"{args.roster}: no such roster file")
        with args.roster.open(newline="", encoding="utf-8") as f:
            people = [dict(r) for r in csv.DictReader(f)]
        if not people or "participant" not in people[0]:
            raise UsageError(f"{args.roster}: a CSV with a participant column (and one row per participant)")
    else:
        if args.participants < 2:
            raise UsageError("--participants: at least 2")
        width = max(2, len(str(args.participants)))
        people = [{"participant": f"P{i:0{width}d}"} for i in range(1, args.participants + 1)]
    protocol = None
    if args.protocol:
        try:
            protocol = safe_load(args.protocol.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise UsageError(f"{args.protocol}: cannot read the protocol ({exc})") from exc
    study = Study.create(args.dir, people, protocol, seed=args.seed, stratify=args.stratify)
    counts = {g: sum(1 for p in study.participants.values() if p["group"] == g) for g in study.protocol.groups}
    print(
        f"created {study.path}: {len(study.participants)} participants, "
        + ", ".join(f"{g} {n}" for g, n in counts.items())
    )
    print(f"protocol: {study.protocol.name}; {len(study.schedule(next(iter(study.participants))))} steps per session")
    return 0


def run_status(args: argparse.Namespace) -> int:
    from dvstear.study.folder import Study

    study = Study(args.dir)
    people = [args.participant] if args.participant else list(study.participants)
    doc: dict[str, Any] = {}
    for p in people:
        nxt = study.next_step(p)
        trials = study.trials(p)
        doc[p] = {
            "group": study.group(p),
            "next": None
            if nxt is None
            else {"step": nxt[0].key, "kind": nxt[0].kind, "ar": nxt[0].ar, "attempt": nxt[1]},
            "done": sorted(study.done_steps(p)),
            "trials": [t.__dict__ for t in trials],
        }
    if args.json:
        print_json(doc)
        return 0
    for p, d in doc.items():
        n = d["next"]
        nxt_text = "finished" if n is None else f"next {n['step']} ({n['kind']}{', AR' if n['ar'] else ''})"
        bad = [t for t in d["trials"] if t["status"] == "interrupted"]
        print(
            f"{p} ({d['group']}): {len(d['done'])} steps done, {nxt_text}"
            + (f"; {len(bad)} interrupted" if bad else "")
        )
        if args.participant:
            for step in study.schedule(p):
                mark = "x" if step.key in d["done"] else " "
                print(f"  [{mark}] {step.key:32s} {step.kind}{' (AR)' if step.ar else ''}")
    return 0


def run_report(args: argparse.Namespace) -> int:
    from dvstear.study.report import write_report
    from dvstear.study.stats import composite_z

    table, groups, composite, doc = _analyse(args)
    extra = {"composite_z": composite_z(table.metrics, composite)} if composite else None
    tlx = None
    if args.study:
        from dvstear.study.folder import Study

        tlx = Study(args.study).tlx_records()
    path = write_report(table, groups, doc, args.out, title=args.title, composite=extra, tlx=tlx)
    print(f"wrote {path} ({len(doc)} metrics, figures and their data in {path.parent / 'figures'})")
    return 0


def _analyse(args: argparse.Namespace) -> tuple[Any, list[str], list[str] | None, dict[str, Any]]:
    from dvstear.study.stats import study_stats
    from dvstear.study.table import read_metrics

    table = read_metrics(args.metrics)
    present = table.group_names()
    if args.groups:
        groups = [g.strip() for g in args.groups.split(",") if g.strip()]
        if len(groups) != 2:
            raise UsageError(f"--groups takes two group names, got {groups}")
        unknown = [g for g in groups if g not in present]
        if unknown:
            raise UsageError(f"{table.source} has no group {unknown} (its groups: {present})")
    else:
        if len(present) != 2:
            raise UsageError(f"{table.source} has the groups {present}: name the two to compare with --groups")
        groups = present
    if not 0.0 < args.alpha < 0.5:
        raise UsageError(f"--alpha must be between 0 and 0.5, got {args.alpha}")
    composite = [c.strip() for c in args.composite.split(",") if c.strip()] if args.composite else None
    doc = study_stats(groups, table.groups, table.metrics, composite, args.variance_test, args.alpha)
    return table, groups, composite, doc


def _pairs(text: str, what: str) -> dict[str, str]:
    out = {}
    for item in text.split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise UsageError(f"{what}: expected name=value items, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def run_tlx(args: argparse.Namespace) -> int:
    from dvstear.study.folder import Study

    study = Study(args.dir)
    raw = _pairs(args.ratings, "--ratings")
    try:
        ratings = {k: float(v) for k, v in raw.items()}
    except ValueError as exc:
        raise UsageError(f"--ratings: numbers 0 to 100 ({exc})") from None
    choices = [c.strip() for c in args.choices.split(",")] if args.choices else None
    scores = study.record_tlx(args.participant, args.task, ratings, choices)
    weighted = "" if scores["weighted"] is None else f", weighted {scores['weighted']:.1f}"
    print(f"{args.participant} {args.task}: NASA-TLX raw {scores['raw']:.1f}{weighted}")
    return 0


def run_success(args: argparse.Namespace) -> int:
    from dvstear.study.folder import Study

    study = Study(args.dir)
    posts = {}
    for k, v in _pairs(args.posts, "--posts").items():
        if v not in ("0", "1"):
            raise UsageError(f"--posts: {k}={v}: 1 for a bead placed, 0 for a miss")
        posts[k] = v == "1"
    study.record_success(args.participant, args.trial, posts)
    print(f"{args.trial}: {sum(posts.values())} of {len(posts)} posts")
    return 0


def run_table(args: argparse.Namespace) -> int:
    from dvstear.study.folder import Study
    from dvstear.study.tables import participant_rows, trial_rows, write_csv

    study = Study(args.dir)

    def progress(k: int, n: int) -> None:
        if k % max(1, n // 10) == 0:
            print(f"reading the recordings: {k} of {n}", flush=True)

    rows = trial_rows(study, progress=progress)
    trials = write_csv(rows, args.trials or study.path / "trials.csv")
    people = write_csv(participant_rows(study, rows, args.phase), args.participants_out or study.path / "metrics.csv")
    bad = [r for r in rows if r["error"]]
    print(
        f"wrote {trials} ({len(rows)} trial attempts"
        + (f", {len(bad)} unreadable: see its error column" if bad else "")
        + ")"
    )
    print(f"wrote {people} ({len(study.participants)} participants, the {args.phase} trials averaged)")
    from dvstear.study.tables import write_parquet

    print(f"wrote {write_parquet(rows, trials.with_suffix('.parquet'))}")
    return 0


def run_stats(args: argparse.Namespace) -> int:
    table, groups, _composite, doc = _analyse(args)
    if args.json:
        print_json(doc)
        return 0
    a, b = groups
    print(f"{table.source}: {a} vs {b}, alpha {args.alpha}")
    for name, r in doc.items():
        ga, gb = r["groups"][a], r["groups"][b]
        miss = ga["missing"] + gb["missing"]
        eff = r["effect"]
        size = f"d {eff['cohen_d']:.2f}" if "cohen_d" in eff else f"r {eff['rank_biserial']:.2f}"
        print(
            f"  {name:24s} {a} {ga['mean']:.3g} +- {ga['sd']:.3g} (n {ga['n']})  "
            f"{b} {gb['mean']:.3g} +- {gb['sd']:.3g} (n {gb['n']})  {r['test']:7s} p = {r['p']:.4g}  {size}"
            + (f"  ({miss} missing)" if miss else "")
        )
    return 0


def run_demo(args: argparse.Namespace) -> int:
    from dvstear.study.folder import Study

    study = Study(args.dir)
    path = study.set_demonstration(args.task, args.recording)
    print(f"{args.task}: the AR trials play {path}")
    return 0


def run_simulate(args: argparse.Namespace) -> int:
    from dvstear.study.simulate import SimulationConfig, simulate_study

    n = args.participants if args.participants is not None else (4 if args.quick else 24)
    rate = args.rate if args.rate is not None else (25.0 if args.quick else 50.0)
    if not rate > 0:
        raise UsageError("--rate must be positive")
    cfg = SimulationConfig(participants=n, quick=args.quick, seed=args.seed, errors=args.errors, robot_rate_hz=rate)
    cfg.rig = args.rig
    say = (lambda _m: None) if args.json else (lambda m: print(m, flush=True))
    doc = simulate_study(args.out, cfg, say=say, executor=executor_config(args))
    if args.json:
        print_json(doc)
    return 0


def run_next(args: argparse.Namespace) -> int:
    import sys

    from dvstear.cli.record import check_rig_or_oracle
    from dvstear.study.folder import Study

    study = Study(args.dir)
    nxt = study.next_step(args.participant)
    if nxt is None:
        print(f"{args.participant} has finished the session")
        return 0
    step, attempt = nxt
    ar = " with the expert's ghosts (AR)" if step.ar else ""
    print(f"{args.participant} ({study.group(args.participant)}): next {step.key}, a {step.kind}{ar}", flush=True)
    if step.kind == "break":
        return _next_break(study, args)
    if step.kind == "questionnaire":
        return _next_questionnaire(study, args, step.task, sys.stdin.isatty())
    if args.source is None:
        raise UsageError("a trial needs --source: ros1 or ros2 (the robot), or sim (the twin's participant)")
    if not 0.25 <= args.speed <= 2.0:
        raise UsageError("--speed: 0.25 to 2")
    kind, cfg = source_config(args, task=step.task)
    oracle = check_rig_or_oracle(args, kind)
    if kind == "sim":
        from dvstear.study.simulate import twin_participant

        cfg.seed = study.seed  # the study's robot
        cfg.twin_overrides = twin_participant(study, args.participant, step, attempt)
        performer = cfg.twin_overrides["performer"]
        print(
            f"the twin's novice stands in for {args.participant} (speed {performer.speed:.2f}, "
            f"tremor {performer.tremor_m * 1e3:.1f} mm)",
            flush=True,
        )
    return _next_trial(study, args, kind, cfg, oracle)


def _next_trial(study: Any, args: argparse.Namespace, kind: str, cfg: Any, oracle: bool) -> int:
    from dvstear.backends import open_sources
    from dvstear.calibration.rig import Rig
    from dvstear.cli.record import _print_event
    from dvstear.signals import stop_on_signals
    from dvstear.study.runner import TrialOptions, calibrate_with, run_trial

    show = "window" if args.window else (None if args.show_ar == "none" else args.show_ar)
    rig = None if oracle else Rig(args.rig)
    stop = {"asked": False}
    calibrate = calibrate_with(rig)

    with open_sources(kind, cfg) as src:
        opts = TrialOptions(
            pedal="camera",
            max_duration_s=args.max_duration,
            show_ar=show,
            speed=args.speed,
            record_video=args.video,
            on_event=_print_event,
        )
        with stop_on_signals(lambda: stop.update(asked=True)):
            res = run_trial(
                study,
                args.participant,
                src,
                calibrate,
                opts,
                rig=rig,
                oracle=oracle,
                stop=lambda: stop["asked"],
            )
        outcome = src.twin.run.outcome if src.twin is not None else {}
    print(f"{res.name}: {res.status}, {res.duration_s:.1f} s, {res.gaps} gaps; in {res.path}")
    entered = False
    if kind == "sim":
        from dvstear.study.simulate import enter_twin_success

        entered = enter_twin_success(study, args.participant, res, outcome)
        if entered:
            print("the twin's per-post success entered (a dropped bead misses its post)")
    if not entered and res.step.task == "pick-and-place":
        print(
            f"enter the per-post success: dvstear study success {study.path} --participant "
            f"{args.participant} --trial {res.name} --posts F1=1,F2=0,..."
        )
    return 0 if res.status == "done" else 1


def _next_break(study: Any, args: argparse.Namespace) -> int:
    from dvstear.study.runner import run_break

    def tick(left: float, total: float) -> None:
        if int(left) % 30 == 0 or left < 10:
            print(f"  break: {int(left) // 60}:{int(left) % 60:02d} left of {total / 60:.0f} min", flush=True)

    step = run_break(study, args.participant, wait=not args.no_wait, tick=tick)
    print(f"{step.key} done" + (" (not waited: --no-wait)" if args.no_wait else ""))
    return 0


def _next_questionnaire(study: Any, args: argparse.Namespace, task: str, interactive: bool) -> int:
    from dvstear.study.tlx import PAIRS, SUBSCALES

    if args.source == "sim":
        from dvstear.study.simulate import simulated_answers

        ratings, choices = simulated_answers(study, args.participant, task)
        print("the twin's simulated participant answers")
    elif interactive:
        ratings = {}
        for sub in SUBSCALES:
            ratings[sub] = _ask_number(f"  {sub} (0-100): ")
        print("  for each pair, which contributed more to the workload of this task?")
        choices = []
        for a, b in PAIRS:
            choices.append(_ask_choice(f"  {a} or {b}? ", (a, b)))
    else:
        print(
            f"enter the answers: dvstear study tlx {study.path} --participant {args.participant} --task {task} "
            "--ratings mental=..,physical=..,temporal=..,performance=..,effort=..,frustration=.. --choices ..."
        )
        return 0
    scores = study.record_tlx(args.participant, task, ratings, choices)
    print(f"{args.participant} {task}: NASA-TLX raw {scores['raw']:.1f}, weighted {scores['weighted']:.1f}")
    return 0


def _ask_number(prompt: str) -> float:
    while True:
        text = input(prompt).strip()
        try:
            v = float(text)
        except ValueError:
            print("  a number from 0 to 100")
            continue
        if 0.0 <= v <= 100.0:
            return v
        print("  a number from 0 to 100")


def _ask_choice(prompt: str, options: tuple[str, str]) -> str:
    while True:
        text = input(prompt).strip().lower()
        for o in options:
            if text and o.startswith(text):
                return o
        print(f"  {options[0]} or {options[1]}")
