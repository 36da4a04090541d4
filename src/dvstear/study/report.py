"""The study's report: the paper's Figures 8 and 9 (box plots per metric, AR against No AR, every
participant's point over the box, the test and its p-value), a table, HTML, and the CSV behind
every figure.

Input: the per-participant table of :mod:`dvstear.study.table` (the metrics of every evaluation
trial averaged per participant, or any lab's own) and the statistics of :func:`dvstear.study.stats.study_stats`.
"""

from __future__ import annotations

import csv
import html
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dvstear.study.table import MetricsTable

__all__ = ["write_report"]

_COLOURS = ("#2a7ab8", "#c8553d")


def _stars(p: float) -> str:
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else "n.s."


def write_report(
    table: MetricsTable,
    groups: Sequence[str],
    doc: Mapping[str, Any],
    out: str | Path,
    title: str = "Training study",
    composite: Mapping[str, Any] | None = None,
    tlx: Sequence[Mapping[str, Any]] | None = None,
    notes: Sequence[str] = (),
) -> Path:
    """``out/report.html`` with one box plot per metric (``out/figures/<metric>.png``, its data in
    ``out/figures/<metric>.csv``) and a statistics table per task (metrics named ``<task>_<metric>``;
    the others under "all"); with ``tlx`` (one record per participant and task: ``participant``,
    ``group``, ``task``, ``ratings``, ``raw``, ``weighted``, as the study folder stores them) a
    NASA-TLX panel per task: each subscale and the raw and weighted scores per group, with the
    paper's test for each. ``notes``: lines said at the top (where the data came from). Returns the
    HTML's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(out)
    figs = root / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    labels = np.asarray(table.groups)
    rng = np.random.default_rng(0)  # the points' horizontal jitter only
    cols = dict(table.metrics)
    if composite is not None:
        cols.update(composite)
    entries = []
    for name, r in doc.items():
        if name not in cols:
            continue
        values = np.asarray(cols[name], dtype=np.float64)
        with (figs / f"{name}.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["participant", "group", name])
            for pid, g, v in zip(table.participants, table.groups, values, strict=True):
                w.writerow([pid, g, "" if not np.isfinite(v) else f"{v:.6g}"])
        fig, ax = plt.subplots(figsize=(3.4, 3.6), dpi=110)
        data = [values[(labels == g) & np.isfinite(values)] for g in groups]
        ax.boxplot(data, widths=0.55, showfliers=False, medianprops={"color": "black"})
        for k, (d, c) in enumerate(zip(data, _COLOURS, strict=False), start=1):
            ax.scatter(k + rng.uniform(-0.12, 0.12, d.size), d, s=16, color=c, alpha=0.8, zorder=3)
        ax.set_xticks([1, 2], [f"{g}\n(n={len(d)})" for g, d in zip(groups, data, strict=True)])
        ax.set_title(name.replace("_", " "), fontsize=10)
        top = max((float(d.max()) for d in data if d.size), default=1.0)
        low = min((float(d.min()) for d in data if d.size), default=0.0)
        span = max(top - low, 1e-9)
        ax.plot(
            [1, 1, 2, 2], [top + 0.05 * span, top + 0.09 * span, top + 0.09 * span, top + 0.05 * span], "k-", lw=0.8
        )
        ax.text(1.5, top + 0.11 * span, f"{r['test']} p = {r['p']:.3g} {_stars(r['p'])}", ha="center", fontsize=8)
        ax.set_ylim(low - 0.08 * span, top + 0.25 * span)
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        fig.savefig(figs / f"{name}.png")
        plt.close(fig)
        entries.append((name, r))
    sections = []
    for task, names in _by_task([n for n, _ in entries]).items():
        mine = [(n, r) for n, r in entries if n in names]
        rows = [_row(n, r, groups, task) for n, r in mine]
        imgs = "".join(
            f'<figure><img src="figures/{html.escape(n)}.png" alt="{html.escape(n)}">'
            f'<figcaption><a href="figures/{html.escape(n)}.csv">data</a></figcaption></figure>'
            for n, _ in mine
        )
        panel = ""
        if tlx:
            recs = [t for t in tlx if t.get("task") == task]
            if recs:
                fig_name, tlx_rows = _tlx_panel(task, recs, groups, figs, plt)
                panel = (
                    f"<h3>NASA-TLX</h3><table><tr>{_head(groups)}</tr>{''.join(tlx_rows)}</table>"
                    f'<figure><img src="figures/{fig_name}.png" alt="NASA-TLX {html.escape(task)}">'
                    f'<figcaption><a href="figures/{fig_name}.csv">data</a></figcaption></figure>'
                )
        heading = html.escape(task) if task else "all metrics"
        sections.append(f"<h2>{heading}</h2><table><tr>{_head(groups)}</tr>{''.join(rows)}</table>{imgs}{panel}")
    note_html = "".join(f"<p class=note>{html.escape(n)}</p>" for n in notes)
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1200px}} table{{border-collapse:collapse;font-size:14px}}
td,th{{border:1px solid #ccc;padding:4px 8px;text-align:left}} figure{{display:inline-block;margin:6px}}
figcaption{{font-size:12px;text-align:center}} .note{{background:#fff6d8;padding:6px 10px}}</style></head><body>
<h1>{html.escape(title)}</h1>{note_html}
<p>{len(table.participants)} participants from <code>{html.escape(table.source)}</code>:
{html.escape(groups[0])} against {html.escape(groups[1])}. Per metric, Shapiro-Wilk per group at 0.05;
both normal: a test of equal variances, then Student's or Welch's t-test; otherwise the Wilcoxon
rank-sum test (the paper's procedure). Each point is a participant; the boxes span the quartiles with
the median.</p>
{"".join(sections)}
</body></html>"""
    path = root / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


def _head(groups: Sequence[str]) -> str:
    cols = ("metric", groups[0], groups[1], "normal", "equal variance", "test", "p", "effect", "missing")
    return "".join(f"<th>{html.escape(h)}</th>" for h in cols)


def _row(name: str, r: Mapping[str, Any], groups: Sequence[str], task: str = "") -> str:
    ga, gb = (r["groups"][g] for g in groups)
    eff = r["effect"]
    size = (
        f"d = {eff['cohen_d']:.2f}, 95 % CI of the difference [{eff['ci95'][0]:.3g}, {eff['ci95'][1]:.3g}]"
        if "cohen_d" in eff
        else f"r = {eff['rank_biserial']:.2f}, shift {eff['hodges_lehmann']:.3g}"
    )
    missing = ga["missing"] + gb["missing"]
    label = name[len(task) + 1 :] if task and name.startswith(task + "_") else name
    cells = (
        label,
        f"{ga['mean']:.3g} ± {ga['sd']:.3g} (n={ga['n']})",
        f"{gb['mean']:.3g} ± {gb['sd']:.3g} (n={gb['n']})",
        "yes" if r["normal"] else "no",
        "—" if r["equal_variance"] is None else ("yes" if r["equal_variance"] else "no"),
        r["test"],
        f"{r['p']:.4g} {_stars(r['p'])}",
        size,
        missing or "",
    )
    return "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>"


def _by_task(names: Sequence[str]) -> dict[str, list[str]]:
    """Metrics named ``<task>_<metric>`` by task (a prefix two or more metrics share), the rest under ""."""
    prefix = {n: n.split("_", 1)[0] for n in names if "_" in n}
    counts: dict[str, int] = {}
    for p in prefix.values():
        counts[p] = counts.get(p, 0) + 1
    out: dict[str, list[str]] = {}
    for n in names:
        task = prefix.get(n, "")
        out.setdefault(task if counts.get(task, 0) >= 2 else "", []).append(n)
    return out


def _tlx_panel(
    task: str, recs: Sequence[Mapping[str, Any]], groups: Sequence[str], figs: Path, plt: Any
) -> tuple[str, list[str]]:
    """One figure: each subscale, raw and weighted, a box per group; the CSV; a table row each."""
    from dvstear.study.stats import compare_groups
    from dvstear.study.tlx import SUBSCALES

    name = f"{task}_nasa-tlx"
    scales = [*SUBSCALES, "raw", "weighted"]

    def value(rec: Mapping[str, Any], sc: str) -> float:
        v = rec.get(sc) if sc in ("raw", "weighted") else (rec.get("ratings") or {}).get(sc)
        return float("nan") if v is None else float(v)

    with (figs / f"{name}.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["participant", "group", *scales])
        for rec in recs:
            w.writerow([rec["participant"], rec["group"], *(f"{value(rec, sc):.6g}" for sc in scales)])
    fig, ax = plt.subplots(figsize=(9.0, 3.6), dpi=110)
    rng = np.random.default_rng(1)
    rows = []
    for k, sc in enumerate(scales):
        per = [np.array([value(r, sc) for r in recs if r["group"] == g]) for g in groups]
        per = [v[np.isfinite(v)] for v in per]
        for j, (v, c) in enumerate(zip(per, _COLOURS, strict=False)):
            x = 3 * k + j + 1
            if v.size:
                box = ax.boxplot(
                    [v], positions=[x], widths=0.7, showfliers=False, medianprops={"color": "black"}, patch_artist=True
                )
                box["boxes"][0].set(facecolor=c, alpha=0.25)
                ax.scatter(x + rng.uniform(-0.15, 0.15, v.size), v, s=10, color=c, alpha=0.8, zorder=3)
        if all(v.size >= 2 for v in per):
            r = compare_groups(per[0], per[1], (groups[0], groups[1]))
            ax.text(3 * k + 1.5, 104, f"p={r['p']:.2g}", ha="center", fontsize=7)
            rows.append(_row(sc, r, groups))
    ax.set_xticks([3 * k + 1.5 for k in range(len(scales))], scales, fontsize=8)
    ax.set_ylim(-3, 110)
    ax.set_ylabel("0 to 100")
    ax.set_title(f"NASA-TLX, {task}: {groups[0]} (blue) and {groups[1]} (red)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(figs / f"{name}.png")
    plt.close(fig)
    return name, rows
