"""The study's statistics against scipy on data with known properties, and the CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from dvstear.study.stats import StatsError, compare_groups, composite_z, f_test, study_stats
from dvstear.study.table import TableError, read_metrics


def _normal(seed: int, n: int, mean: float, sd: float) -> np.ndarray:
    """Normal samples that pass Shapiro-Wilk (the first draw from ``seed`` on that does)."""
    rng = np.random.default_rng(seed)
    while True:
        x = rng.normal(mean, sd, n)
        if stats.shapiro(x).pvalue > 0.3:
            return x


def test_normal_groups_with_equal_variance_take_students_t():
    a, b = _normal(1, 12, 10.0, 2.0), _normal(2, 12, 12.0, 2.0)
    assert f_test(a, b)[1] > 0.05  # the data's own property, checked independently below
    r = compare_groups(a, b, ("AR", "NoAR"))
    assert r["test"] == "student" and r["normal"] and r["equal_variance"] is True
    assert r["p"] == pytest.approx(stats.ttest_ind(a, b, equal_var=True).pvalue, abs=1e-6)
    g = r["groups"]["AR"]
    assert g["n"] == 12 and g["mean"] == pytest.approx(a.mean()) and g["sd"] == pytest.approx(a.std(ddof=1))
    # Cohen's d with the pooled SD, and a 95 % interval of the difference by Student's df
    pooled = np.sqrt((11 * a.var(ddof=1) + 11 * b.var(ddof=1)) / 22)
    assert r["effect"]["cohen_d"] == pytest.approx((a.mean() - b.mean()) / pooled)
    lo, hi = r["effect"]["ci95"]
    se = pooled * np.sqrt(2 / 12)
    half = stats.t.ppf(0.975, 22) * se
    assert lo == pytest.approx(a.mean() - b.mean() - half) and hi == pytest.approx(a.mean() - b.mean() + half)


def test_normal_groups_with_unequal_variance_take_welch():
    a, b = _normal(3, 12, 10.0, 1.0), _normal(4, 12, 11.0, 5.0)
    r = compare_groups(a, b)
    assert r["test"] == "welch" and r["equal_variance"] is False
    assert r["variance_test"]["name"] == "f" and r["variance_test"]["p"] < 0.05
    assert r["p"] == pytest.approx(stats.ttest_ind(a, b, equal_var=False).pvalue, abs=1e-6)
    # Welch-Satterthwaite degrees of freedom
    va, vb = a.var(ddof=1) / 12, b.var(ddof=1) / 12
    df = (va + vb) ** 2 / (va**2 / 11 + vb**2 / 11)
    assert r["effect"]["df"] == pytest.approx(df)
    lev = compare_groups(a, b, variance_test="levene")
    assert lev["variance_test"]["p"] == pytest.approx(stats.levene(a, b).pvalue, abs=1e-9)


def test_the_f_test_is_matlabs_vartest2():
    a = np.array([4.1, 5.2, 6.3, 5.5, 4.9, 6.1, 5.0])
    b = np.array([3.0, 7.9, 5.1, 8.8, 2.2, 6.4])
    f_stat, p = f_test(a, b)
    # by hand: F = s_a^2 / s_b^2 with (6, 5) degrees of freedom, two-sided
    Fh = a.var(ddof=1) / b.var(ddof=1)
    assert f_stat == pytest.approx(Fh)
    assert p == pytest.approx(2 * min(stats.f.cdf(Fh, 6, 5), stats.f.sf(Fh, 6, 5)))
    assert f_test(b, a)[1] == pytest.approx(p)  # symmetric in the groups


def test_skewed_groups_take_the_rank_sum_test():
    rng = np.random.default_rng(5)
    a, b = rng.lognormal(0.0, 1.2, 12), rng.lognormal(0.8, 1.2, 12)
    assert min(stats.shapiro(a).pvalue, stats.shapiro(b).pvalue) < 0.05
    r = compare_groups(a, b)
    assert r["test"] == "ranksum" and r["normal"] is False and r["equal_variance"] is None
    # 12 + 12 values: the normal approximation with the continuity correction (MATLAB's ranksum)
    assert r["method"] == "asymptotic"
    ref = stats.mannwhitneyu(a, b, alternative="two-sided", method="asymptotic", use_continuity=True)
    assert r["p"] == pytest.approx(ref.pvalue, abs=1e-6)
    small = compare_groups(a[:6], b[:7])
    assert small["test"] == "ranksum" and small["method"] == "exact"
    assert small["p"] == pytest.approx(stats.mannwhitneyu(a[:6], b[:7], method="exact").pvalue, abs=1e-6)
    pairs = (a[:, None] - b[None, :]).ravel()
    assert r["effect"]["hodges_lehmann"] == pytest.approx(np.median(pairs))
    u = stats.mannwhitneyu(a, b).statistic
    assert r["effect"]["rank_biserial"] == pytest.approx(2 * u / 144 - 1)


def test_other_group_sizes_and_missing_values():
    a, b = _normal(6, 9, 5.0, 1.0), _normal(7, 15, 5.5, 1.0)
    a_missing = np.concatenate([a, [np.nan, np.nan]])
    r = compare_groups(a_missing, b, ("AR", "NoAR"))
    assert r["groups"]["AR"]["n"] == 9 and r["groups"]["AR"]["missing"] == 2 and r["groups"]["NoAR"]["n"] == 15
    ref = compare_groups(a, b, ("AR", "NoAR"))
    assert r["p"] == ref["p"] and r["test"] == ref["test"]
    with pytest.raises(StatsError, match="group AR has 1 value"):
        compare_groups([1.0, np.nan], b, ("AR", "NoAR"))
    # two values cannot be tested for normality: the rank-sum test, said so
    r2 = compare_groups([1.0, 2.0], b)
    assert r2["test"] == "ranksum" and r2["shapiro"]["A"]["normal"] is False and r2["shapiro"]["A"]["p"] is None


def test_the_composite_z_score_and_the_whole_table():
    rng = np.random.default_rng(8)
    n = 24
    group = ["AR"] * 12 + ["NoAR"] * 12
    duration = np.r_[rng.normal(100, 10, 12), rng.normal(130, 10, 12)]
    collisions = np.r_[rng.normal(3, 1, 12), rng.normal(6, 1, 12)]
    success = np.r_[rng.normal(9, 1, 12), rng.normal(7, 1, 12)]
    cols = {"duration": duration, "collisions": collisions, "success": success}
    z = composite_z(cols, ["duration", "collisions", "-success"])
    expect = sum(s * (v - v.mean()) / v.std(ddof=1) for s, v in ((1, duration), (1, collisions), (-1, success)))
    np.testing.assert_allclose(z, expect)
    assert z[:12].mean() < z[12:].mean()  # lower is better: the AR group
    doc = study_stats(["AR", "NoAR"], group, cols, composite=["duration", "collisions", "-success"])
    assert set(doc) == {"duration", "collisions", "success", "composite_z"} and len(group) == n
    for r in doc.values():
        assert r["test"] in ("student", "welch", "ranksum") and 0.0 <= r["p"] <= 1.0
        assert set(r["groups"]) == {"AR", "NoAR"}
    with pytest.raises(StatsError, match="no participant in group 'Control'"):
        study_stats(["AR", "Control"], group, cols)
    with pytest.raises(StatsError, match="no metric 'speed'"):
        composite_z(cols, ["speed"])


def _study(*args: str) -> subprocess.CompletedProcess:
    """``dvstear study ARGS`` in its own process."""
    return subprocess.run(
        [sys.executable, "-m", "dvstear.cli.main", "study", *args], capture_output=True, text=True, timeout=120
    )


def _csv(tmp_path, text: str):
    p = tmp_path / "metrics.csv"
    p.write_text(text)
    return p


@pytest.mark.slow
def test_the_cli_prints_the_issues_json(tmp_path):
    rng = np.random.default_rng(9)
    rows = ["participant,group,duration_s,collisions,nasa_tlx"]
    for i in range(24):
        g = "AR" if i % 2 else "NoAR"
        d = rng.normal(100 if g == "AR" else 120, 10)
        c = "" if i == 5 else f"{rng.poisson(3 if g == 'AR' else 5)}"  # one missing value
        rows.append(f"P{i + 1:02d},{g},{d:.2f},{c},{rng.normal(50, 10):.1f}")
    f = _csv(tmp_path, "\n".join(rows) + "\n")
    out = _study("stats", "--metrics", str(f), "--groups", "AR,NoAR", "--composite", "duration_s,collisions", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert set(doc) == {"duration_s", "collisions", "nasa_tlx", "composite_z"}
    for r in doc.values():
        assert {"test", "p", "normal", "equal_variance", "groups"} <= set(r)
        assert {"n", "mean", "sd"} <= set(r["groups"]["AR"])
    assert doc["collisions"]["groups"]["NoAR"]["missing"] + doc["collisions"]["groups"]["AR"]["missing"] == 1
    text = _study("stats", "--metrics", str(f))
    assert text.returncode == 0 and "duration_s" in text.stdout and "p =" in text.stdout


def test_bad_tables_say_what_is_wrong(tmp_path):
    with pytest.raises(TableError, match="no 'group' column"):
        read_metrics(_csv(tmp_path, "participant,duration\nP1,3\n"))
    with pytest.raises(TableError, match="duration = 'fast' is not a number"):
        read_metrics(_csv(tmp_path, "participant,group,duration\nP1,AR,fast\n"))
    with pytest.raises(TableError, match="P1 appears twice"):
        read_metrics(_csv(tmp_path, "participant,group,duration\nP1,AR,3\nP1,NoAR,4\n"))
    t = read_metrics(_csv(tmp_path, "participant,group,duration\nP1,AR,3\nP2,NoAR,NA\n"))
    assert np.isnan(t.metrics["duration"][1]) and t.group_names() == ["AR", "NoAR"]
    f = _csv(tmp_path, "participant,group,d\nP1,A,1\nP2,B,2\nP3,C,3\n")
    out = _study("stats", "--metrics", str(f))
    assert out.returncode != 0 and "name the two to compare with --groups" in out.stderr


def test_the_report_has_a_figure_and_its_data_per_metric(tmp_path):
    rng = np.random.default_rng(10)
    rows = ["participant,group,duration_s,collisions"]
    for i in range(20):
        g = "AR" if i < 10 else "NoAR"
        rows.append(
            f"P{i:02d},{g},{rng.normal(100 if g == 'AR' else 125, 12):.1f},{rng.poisson(4 if g == 'AR' else 7)}"
        )
    f = _csv(tmp_path, "\n".join(rows) + "\n")
    out = _study("report", "--metrics", str(f), "--composite", "duration_s,collisions", "--out", str(tmp_path / "rep"))
    assert out.returncode == 0, out.stderr
    page = (tmp_path / "rep" / "report.html").read_text()
    for name in ("duration_s", "collisions", "composite_z"):
        assert (tmp_path / "rep" / "figures" / f"{name}.png").stat().st_size > 5000
        assert f"figures/{name}.csv" in page
        data = (tmp_path / "rep" / "figures" / f"{name}.csv").read_text().splitlines()
        assert data[0] == f"participant,group,{name}" and len(data) == 21
    assert "welch" in page or "student" in page or "ranksum" in page
