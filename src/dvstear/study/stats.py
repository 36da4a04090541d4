"""The training study's statistics, as the paper ran them (its section "User study", MATLAB), on scipy.stats.

For each metric, two groups (AR and No AR in the paper), one value per participant:

1. normality of each group by Shapiro-Wilk at ``alpha`` (0.05); a group of fewer than 3 values
   cannot be tested and counts as not normal;
2. both normal: equality of variances, by the two-sample F-test by default (MATLAB's ``vartest2``,
   which the paper used: ``F = s1^2 / s2^2``, two-sided), or Levene's test (scipy's default centre,
   the median: the Brown-Forsythe variant); equal: Student's t-test, else Welch's;
3. not normal: the Wilcoxon rank-sum test (Mann-Whitney U, two-sided), with MATLAB ``ranksum``'s
   choice of method: exact when both groups are small (the smaller under 10 and both under 20 in
   all), else the normal approximation with the continuity correction.

Beyond the paper (what a reviewer asks for next): the difference of the means with its 95 %
confidence interval (Student's or Welch-Satterthwaite's degrees of freedom, as the test chosen),
Cohen's d and Hedges' g for the t-tests; for the rank-sum test the Hodges-Lehmann shift (the median
of all pairwise differences) and the rank-biserial correlation.

The composite z-score (the paper's "sum of standardised metrics, lower is better"): each named
metric standardised over all participants (mean 0, SD 1; a metric where higher is better is named
with a leading ``-`` so that it counts negatively), then summed; a participant missing any of them
has no composite.

Missing values (empty or NaN) are left out per metric and counted in ``missing``. Pure functions on
arrays: reading and writing tables is :mod:`dvstear.study.table`'s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from dvstear.errors import DvstearError

Array = NDArray[np.float64]

__all__ = ["ALPHA", "StatsError", "compare_groups", "composite_z", "f_test", "study_stats"]

ALPHA = 0.05


class StatsError(DvstearError):
    """The data cannot be tested as asked (a group missing, too few values)."""


@dataclass(frozen=True)
class _Group:
    name: str
    values: Array
    missing: int


def f_test(a: ArrayLike, b: ArrayLike) -> tuple[float, float]:
    """Two-sample F-test of equal variances, two-sided (MATLAB's ``vartest2``): (F, p)."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    df1, df2 = x.size - 1, y.size - 1
    vx, vy = float(np.var(x, ddof=1)), float(np.var(y, ddof=1))
    if vy == 0.0:
        return (math.inf if vx > 0 else math.nan), (0.0 if vx > 0 else 1.0)
    F = vx / vy
    p = 2.0 * min(float(stats.f.cdf(F, df1, df2)), float(stats.f.sf(F, df1, df2)))
    return F, min(1.0, p)


def _clean(values: ArrayLike) -> tuple[Array, int]:
    v = np.asarray(values, dtype=np.float64).ravel()
    keep = np.isfinite(v)
    return v[keep], int((~keep).sum())


def _ranksum(x: Array, y: Array) -> tuple[float, str]:
    small = min(x.size, y.size) < 10 and x.size + y.size < 20
    method = "exact" if small else "asymptotic"
    res = stats.mannwhitneyu(x, y, alternative="two-sided", method=method, use_continuity=True)
    return float(res.pvalue), method


def compare_groups(
    a: ArrayLike,
    b: ArrayLike,
    names: tuple[str, str] = ("A", "B"),
    variance_test: str = "f",
    alpha: float = ALPHA,
) -> dict[str, Any]:
    """The paper's test for one metric between two groups (module docstring), with effect sizes."""
    if variance_test not in ("f", "levene"):
        raise StatsError(f"the variance test is f or levene, got {variance_test!r}")
    ga = _Group(names[0], *_clean(a))
    gb = _Group(names[1], *_clean(b))
    for g in (ga, gb):
        if g.values.size < 2:
            raise StatsError(f"group {g.name} has {g.values.size} value(s) (after {g.missing} missing): need 2 or more")
    shapiro: dict[str, dict[str, Any]] = {}
    for g in (ga, gb):
        if g.values.size >= 3 and np.ptp(g.values) > 0:
            w, p = stats.shapiro(g.values)
            shapiro[g.name] = {"W": float(w), "p": float(p), "normal": bool(p >= alpha)}
        else:
            # fewer than 3 values (or all equal) cannot be tested for normality: counted as not normal
            shapiro[g.name] = {"W": None, "p": None, "normal": False}
    normal = all(s["normal"] for s in shapiro.values())
    x, y = ga.values, gb.values
    out: dict[str, Any] = {
        "groups": {
            g.name: {
                "n": int(g.values.size),
                "mean": float(g.values.mean()),
                "sd": float(g.values.std(ddof=1)),
                "median": float(np.median(g.values)),
                "missing": g.missing,
            }
            for g in (ga, gb)
        },
        "shapiro": shapiro,
        "normal": normal,
        "alpha": alpha,
    }
    diff = float(x.mean() - y.mean())
    if normal:
        if variance_test == "f":
            stat, pv = f_test(x, y)
            out["variance_test"] = {"name": "f", "F": stat, "p": pv}
        else:
            res = stats.levene(x, y)
            out["variance_test"] = {"name": "levene", "W": float(res.statistic), "p": float(res.pvalue)}
        equal = bool(out["variance_test"]["p"] >= alpha)
        t = stats.ttest_ind(x, y, equal_var=equal)
        out.update({"test": "student" if equal else "welch", "p": float(t.pvalue), "statistic": float(t.statistic)})
        out["equal_variance"] = equal
        nx, ny = x.size, y.size
        vx, vy = float(np.var(x, ddof=1)), float(np.var(y, ddof=1))
        if equal:
            df = nx + ny - 2.0
            se = math.sqrt(((nx - 1) * vx + (ny - 1) * vy) / df * (1.0 / nx + 1.0 / ny))
        else:
            se = math.sqrt(vx / nx + vy / ny)
            df = (vx / nx + vy / ny) ** 2 / ((vx / nx) ** 2 / (nx - 1) + (vy / ny) ** 2 / (ny - 1))
        half = float(stats.t.ppf(1 - alpha / 2, df)) * se
        pooled = math.sqrt(((nx - 1) * vx + (ny - 1) * vy) / (nx + ny - 2.0))
        d = diff / pooled if pooled > 0 else math.nan
        hedges = d * (1.0 - 3.0 / (4.0 * (nx + ny) - 9.0))
        out["effect"] = {
            "mean_difference": diff,
            "ci95": [diff - half, diff + half],
            "df": float(df),
            "cohen_d": d,
            "hedges_g": hedges,
        }
    else:
        p, method = _ranksum(x, y)
        u = float(stats.mannwhitneyu(x, y, alternative="two-sided").statistic)
        pairs = (x[:, None] - y[None, :]).ravel()
        out.update({"test": "ranksum", "p": p, "statistic": u, "method": method, "equal_variance": None})
        out["effect"] = {
            "mean_difference": diff,
            "hodges_lehmann": float(np.median(pairs)),
            # r = 2 U / (n1 n2) - 1: the probability that a value of the first group is larger,
            # minus that it is smaller
            "rank_biserial": 2.0 * u / (x.size * y.size) - 1.0,
        }
    return out


def composite_z(columns: Mapping[str, ArrayLike], spec: Sequence[str]) -> Array:
    """The composite z-score of each row: the sum of the standardised ``spec`` columns (``-name``
    counts a metric where higher is better negatively). NaN where any of them is missing."""
    total: Array | None = None
    for item in spec:
        sign, name = (-1.0, item[1:]) if item.startswith("-") else (1.0, item)
        if name not in columns:
            raise StatsError(f"no metric {name!r} for the composite (have {sorted(columns)})")
        v = np.asarray(columns[name], dtype=np.float64)
        ok = np.isfinite(v)
        if ok.sum() < 2:
            raise StatsError(f"metric {name!r} has fewer than 2 values: it cannot be standardised")
        sd = float(np.std(v[ok], ddof=1))
        if sd == 0.0:
            raise StatsError(f"metric {name!r} is the same for everyone: it cannot be standardised")
        z = sign * (v - float(np.mean(v[ok]))) / sd
        total = z if total is None else total + z
    if total is None:
        raise StatsError("the composite needs at least one metric")
    return total


def study_stats(
    groups: Sequence[str],
    group_of: Sequence[str],
    metrics: Mapping[str, ArrayLike],
    composite: Sequence[str] | None = None,
    variance_test: str = "f",
    alpha: float = ALPHA,
) -> dict[str, Any]:
    """Every metric (and the composite, as ``composite_z``) compared between ``groups`` (two names)."""
    if len(groups) != 2:
        raise StatsError(f"the study compares two groups, got {list(groups)}")
    labels = np.asarray(group_of)
    for g in groups:
        if not (labels == g).any():
            raise StatsError(f"no participant in group {g!r} (groups present: {sorted(set(labels.tolist()))})")
    cols = {k: np.asarray(v, dtype=np.float64) for k, v in metrics.items()}
    if composite:
        cols["composite_z"] = composite_z({k: v for k, v in cols.items()}, composite)
    out: dict[str, Any] = {}
    for name, v in cols.items():
        out[name] = compare_groups(
            v[labels == groups[0]], v[labels == groups[1]], (groups[0], groups[1]), variance_test, alpha
        )
    return out
