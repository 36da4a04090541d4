"""``dvstear study``: the training study's statistics (the paper's user study)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from dvstear.cli.common import UsageError, print_json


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
        dest="study_command", required=True, metavar="{init,status,tlx,success,table,stats,report}"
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
            protocol = yaml.safe_load(args.protocol.read_text())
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
    path = write_report(table, groups, doc, args.out, title=args.title, composite=extra)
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
    rows = trial_rows(study)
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
