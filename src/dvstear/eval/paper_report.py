"""``eval paper``'s report: the measurements of :mod:`dvstear.eval.paper` as HTML, beside the paper's."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_html"]


def _f(m: dict[str, float]) -> str:
    return f"{m['mean']:.2f} &plusmn; {m['std']:.2f}"


def _num(v: float | None) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.4f}"


def _p(t: tuple[float, float], digits: int = 2) -> str:
    return f"{t[0]:.{digits}f} &plusmn; {t[1]:.{digits}f}"


def write_html(out: Path, doc: dict[str, Any]) -> Path:
    """``out/paper.html``: the tables beside the paper's, the plots, the twin's error profile."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    P = doc["paper"]
    rows = []
    for psm in ("PSM1", "PSM3"):
        for k, label in (("x", "|X| mm"), ("y", "|Y| mm"), ("z", "|Z| mm"), ("l2", "L2 mm"), ("angle", "angle deg")):
            rows.append(
                f"<tr><td>{psm}</td><td>{label}</td><td>{_p(P['table_i'][psm][k])}</td>"
                f"<td>{_f(doc['table_i']['rigid'][psm][k])}</td><td>{_f(doc['table_i']['pose'][psm][k])}</td></tr>"
            )
    t1 = "".join(rows)
    t5 = "".join(
        f"<tr><td>{eye}</td><td>{k}</td><td>{_p(P['table_v'][eye][k])}</td><td>{_f(doc['table_v'][eye][k])}</td></tr>"
        for eye in ("left", "right")
        for k in ("x", "y", "z", "l2", "angle")
    )
    t4 = "".join(
        f"<tr><td>{key}</td><td>{_p(P['table_iv'][key.split('/')[0]][key.split('/')[1]])}</td>"
        f"<td>{_f(v['rigid'])}</td><td>{_f(v['pose'])}</td>"
        f"<td>{_f(v['rigid_in_sample']) if v.get('rigid_in_sample', {}).get('n') else 'n/a'}</td></tr>"
        for key, v in sorted(doc["table_iv"].items())
    )
    t3 = "".join(
        f"<tr><td>{eye}</td><td>{_p(P['table_iii'][eye]['l2'])}</td><td>{_f(doc['table_iii'][eye]['l2'])}</td>"
        f"<td>{_p(P['table_iii'][eye]['angle'])}</td><td>{_f(doc['table_iii'][eye]['angle'])}</td></tr>"
        for eye in ("left", "right")
    )
    tut = doc.get("table_ii_tutorial_metric") or {}
    tv_l, tv_p = doc["table_v"]["left"], doc["table_v"]["paper_motions"]
    t2 = "".join(
        f"<tr><td>{eye}</td><td>{_p(P['table_ii'][eye], 3)}</td><td>{_num(tut.get(eye))}</td>"
        f"<td>{doc['table_ii'][eye]:.3f}</td></tr>"
        for eye in ("left", "right")
    )
    g = "".join(
        f"<tr><td>{key}</td>"
        + "".join(
            f"<td>{v['tip_error_mm'][p]['mean']:.2f} / {v['tip_error_mm'][p]['p95']:.2f}</td>" for p in ("PSM1", "PSM3")
        )
        + f"<td>{v['ecm_rotation_deg']:.0f}</td></tr>"
        for key, v in doc["ghosts"].items()
    )
    fig, ax = plt.subplots(figsize=(8, 3.5))
    labels = list(doc["ghosts"])
    for i, arm in enumerate(("PSM1", "PSM3")):
        ax.bar(
            np.arange(len(labels)) + 0.38 * i,
            [doc["ghosts"][lb]["tip_error_mm"][arm]["mean"] for lb in labels],
            0.38,
            label=arm,
        )
    ax.axhline(3.86, ls="--", color="k", lw=0.8, label="paper, real dVRK (3.86 mm)")
    ax.set_xticks(np.arange(len(labels)) + 0.19, labels)
    ax.set_ylabel("ghost tip error, mean (mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "ghosts.png", dpi=110)
    plt.close(fig)
    temporal = doc["temporal"]
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
        "table{border-collapse:collapse;margin:.5em 0 1.5em}"
        "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}"
    )
    quick = " (quick protocol)" if doc["quick"] else ""
    html = f"""<!doctype html><html><head><meta charset="utf-8">
<title>dvstear: the paper's measurements on the twin</title><style>{style}</style></head><body>
<h1>The paper's measurements, reproduced on the twin</h1>
<p>Twin error profile <b>{doc["errors"]}</b>, setup {doc["setup"]}, seed {doc["seed"]}{quick};
the endoscope moved before and during the recording and during the playbacks. Every calibration is estimated from
rendered images and reported kinematics; the twin's truth is only the reference. Paper: real dVRK.</p>
<h2>Table I: pose estimation (left camera)</h2>
<p>The paper's protocol: a {1000 * doc["table_i"]["protocol"]["marker_m"]:.0f} mm ArUco marker on a block in the jaws
(as grasped, {1000 * doc["table_i"]["protocol"]["grasp_error_m"]:.1f} mm and
{doc["table_i"]["protocol"]["grasp_error_deg"]:.1f} deg per axis off its CAD pose), the pipeline's pose of it against
its PnP in the rendered left image. The recorded tool against where it really was (rigid correction): PSM1
{doc["table_i"]["rigid"]["PSM1"]["truth_l2"]["mean"]:.2f} mm,
PSM3 {doc["table_i"]["rigid"]["PSM3"]["truth_l2"]["mean"]:.2f} mm.</p>
<table><tr><th>PSM</th><th></th><th>paper</th>
<th>twin, rigid (paper's)</th><th>twin, pose-dependent</th></tr>{t1}</table>
<h2>Table II: camera calibration, reprojection error (px)</h2>
<p>The paper's figure is OpenCV's tutorial metric (its code divides each view's residual norm by
its number of corners: the RMS over 8 on its 8 x 8 board; the authors' files give 0.22-0.26 px RMS
for the calibration behind it); the twin's in that metric and as an RMS beside it.</p>
<table><tr><th>eye</th><th>paper (tutorial metric)</th><th>twin (tutorial metric)</th>
<th>twin (RMS)</th></tr>{t2}</table>
<h2>Table III: hand-eye on held-out motions</h2>
<table><tr><th>eye</th><th>paper mm</th><th>twin mm</th><th>paper deg</th><th>twin deg</th></tr>{t3}</table>
<h2>Table IV: API correction on held-out touches (mm)</h2>
<p>The paper fits 8 touches and tests on 8 others; the authors' published code reports the residual
on the touches it fitted (its test split is switched off, and would test on fitted touches if on):
the twin's rigid correction on its own fit touches in the last column.</p>
<table><tr><th>PSM / eye</th><th>paper</th><th>twin, rigid</th><th>twin, pose-dependent</th>
<th>twin, rigid on its fit touches</th></tr>{t4}</table>
<h2>Table V: scene registration against an optical tracker</h2>
<p>The tracker: {doc["table_v"]["tracker"]["noise_mm"]:.2f} mm /
{doc["table_v"]["tracker"]["noise_deg"]:.2f} deg RMS noise, its rigid body's mount
{doc["table_v"]["tracker"]["mount_error_mm"]:.1f} mm / {doc["table_v"]["tracker"]["mount_error_deg"]:.1f} deg
off the CAD's <code>track_T_s</code> (as far as the paper's was: measured on its own tracker data). The task
carried to {doc["table_v"]["n"]} poses {doc["table_v"]["distance_mm"]:.0f} mm in front of the still endoscope
({doc["table_v"]["frames_per_pose"]} frames each), turned by {tv_l["motions"]["turn_deg"]["mean"]:.1f} deg and
shifted by {tv_l["motions"]["shift_mm"]["mean"]:.1f} mm on average from its first pose (the paper's:
{tv_p["turn_deg_mean"]:.1f} deg, {tv_p["shift_mm_mean"]:.1f} mm at {tv_p["distance_mm"]:.0f} mm). Compared poses:
left {tv_l["compared"]}, right {doc["table_v"]["right"]["compared"]} of {doc["table_v"]["n"] - 1}. The
registration alone, against the true motions: left {tv_l["registration_alone"]["l2"]["mean"]:.2f} mm /
{tv_l["registration_alone"]["angle"]["mean"]:.2f} deg, right
{doc["table_v"]["right"]["registration_alone"]["l2"]["mean"]:.2f} mm /
{doc["table_v"]["right"]["registration_alone"]["angle"]["mean"]:.2f} deg (the paper's, once its tracker's mount
is fitted on its own data: 2.47 / 6.65 mm, 2.69 / 7.34 deg).</p>
<table><tr><th>eye</th><th></th><th>paper</th><th>twin</th></tr>{t5}</table>
<h2>Temporal calibration</h2><p>video latency estimated {temporal["latency_ms"]:.1f} ms
(the twin's mean {temporal["true_mean_ms"]:.1f} ms).</p>
<h2>Ghosts over other setups, the endoscope moving (tip error mean / p95, mm)</h2>
<table><tr><th>setup / correction</th><th>PSM1</th><th>PSM3</th><th>ECM rotation deg</th></tr>{g}</table>
<img src="ghosts.png"><pre>{doc["calibration_tables"]}</pre></body></html>"""
    path = out / "paper.html"
    path.write_text(html, encoding="utf-8")
    return path
