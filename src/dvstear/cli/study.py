"""``dvstear study``: the training study's statistics (the paper's user study)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dvstear.cli.common import UsageError, print_json


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "study",
        help="the training study: statistics of per-participant metrics (AR vs No AR)",
        description="The paper's user-study analysis: per metric, Shapiro-Wilk per group, then a variance test and "
        "Student's or Welch's t-test, or the Wilcoxon rank-sum test; effect sizes and confidence intervals.",
    )
    ssub = parser.add_subparsers(dest="study_command", required=True, metavar="{stats}")
    st = ssub.add_parser(
        "stats",
        help="compare two groups on every metric of a per-participant CSV",
        description="Input: one row per participant with columns participant, group, then one column per metric "
        "(an empty cell is a missing value: left out of that metric and counted). Each metric: group means and SDs, "
        "Shapiro-Wilk per group at --alpha; both normal: the F-test of variances (MATLAB's vartest2, as the paper; "
        "--variance-test levene for Levene's), then Student's or Welch's t-test; else the rank-sum test.",
    )
    st.add_argument("--metrics", type=Path, required=True, help="CSV: participant,group,<metric>,...")
    st.add_argument("--groups", help="the two groups to compare, e.g. AR,NoAR (default: the two in the file)")
    st.add_argument(
        "--composite",
        help="metrics of the composite z-score, comma-separated; -name for one where higher is better",
    )
    st.add_argument("--variance-test", choices=["f", "levene"], default="f")
    st.add_argument("--alpha", type=float, default=0.05)
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=run_stats)


def run_stats(args: argparse.Namespace) -> int:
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
