"""A consensus of demonstrations: several recordings of one task aligned in time and averaged on SE(3).

Each input is resampled on its own clock at the inputs' rate (task-frame tool poses by SLERP and
linear interpolation, wrist joints and jaws linearly), then aligned to a reference by dynamic time
warping (``dtaidistance``'s C implementation: the quadratic recurrence is what no numpy expression
does well) on per-sample features of every PSM: the tool tip in mm, its orientation (a
sign-aligned quaternion scaled so that 1 rad counts as 30 mm) and the jaw (1 rad as 20 mm). The
recordings' segment marks are anchors: each stretch between two marks is warped on its own, so
``start``, ``half_way`` and ``end`` line up exactly. At each reference sample the matched samples
of every input are averaged (positions arithmetically, rotations by the chordal L2 mean of
``scipy.spatial.transform.Rotation.mean``, joints and jaws arithmetically), then the reference is
replaced by that mean and the alignment done again (DTW barycentre averaging, ``iterations``
times). The mean is timed by the inputs' mean time at each aligned sample and resampled uniformly.

Its spread per sample (RMS distance of the matched tips from the mean, in mm; mean angle from the
mean rotation, in degrees; jaw standard deviation) goes into the written recording as
``/PSMx/consensus_spread`` (a ``JointState`` with those three "joints"), beside the normal topics.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from dvstear.errors import DvstearError
from dvstear.recording.reader import Recording

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = ["Consensus", "consensus", "jerk_rms", "write_consensus"]

ROT_MM_PER_RAD = 30.0
JAW_MM_PER_RAD = 20.0
SPREAD_NAMES = ("position_mm", "rotation_deg", "jaw_rad")


@dataclass
class _Demo:
    """One input on a uniform grid: per PSM the tip position, rotation, wrist joints and jaw."""

    t: Array  # seconds from the first sample
    p: dict[str, Array]  # (N, 3) m
    q: dict[str, Array]  # (N, 4) xyzw, sign-continuous
    joints: dict[str, Array]  # (N, K)
    jaw: dict[str, Array]  # (N,)
    anchors: list[int]  # sample index of each segment mark (in the names' order)
    start_ns: int = 0


@dataclass
class Consensus:
    """The mean demonstration: on a uniform grid from 0 s, per PSM the pose, joints, jaw and spread."""

    rate_hz: float
    psms: tuple[str, ...]
    s_T_psm: dict[str, Array]  # (N, 4, 4)
    joints: dict[str, Array]
    joint_names: dict[str, list[str]]
    jaw: dict[str, Array]
    spread: dict[str, Array]  # (N, 3): position mm, rotation deg, jaw rad
    segments: list[tuple[str, float]]  # name, seconds
    inputs: list[str] = field(default_factory=list)
    durations_s: list[float] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        n = len(next(iter(self.s_T_psm.values())))
        return (n - 1) / self.rate_hz


def jerk_rms(p: Array, rate_hz: float) -> float:
    """RMS of the third time derivative of a path (m/s^3, by finite differences): how unsmooth it is."""
    if len(p) < 4:
        return 0.0
    j = np.diff(np.asarray(p, dtype=np.float64), n=3, axis=0) * rate_hz**3
    return float(np.sqrt(np.mean(np.sum(j**2, axis=1))))


def _rate_of(rec: Recording, psm: str) -> float:
    st = rec.stamps[f"/{psm}/task_cp"]
    return 1e9 / float(np.median(np.diff(st)))


def _resample(rec: Recording, psms: Sequence[str], rate_hz: float, segment_names: Sequence[str]) -> _Demo:
    first = max(int(rec.stamps[f"/{p}/task_cp"][0]) for p in psms)
    last = min(int(rec.stamps[f"/{p}/task_cp"][-1]) for p in psms)
    seg = {str(s["name"]): int(s["stamp_ns"]) for s in rec.segments if "stamp_ns" in s}
    if all(n in seg for n in segment_names):  # the demonstration is the part between its marks
        first = max(first, seg[segment_names[0]])
        last = min(last, seg[segment_names[-1]])
    if last - first < 1e9:
        raise DvstearError(f"{rec.path}: less than a second of {', '.join(psms)} to average")
    t_ns = first + np.arange(0, last - first + 1, round(1e9 / rate_hz), dtype=np.int64)
    d = _Demo(((t_ns - first) * 1e-9).astype(np.float64), {}, {}, {}, {}, [], first)
    for psm in psms:
        st, T = rec.s_T_psm(psm)
        st, keep = np.unique(st, return_index=True)
        T = T[keep]
        d.p[psm] = np.stack([np.interp(t_ns, st, T[:, k, 3]) for k in range(3)], axis=1)
        rot = Slerp(st.astype(np.float64), Rotation.from_matrix(T[:, :3, :3]))(t_ns.astype(np.float64))
        q = rot.as_quat()
        flip = np.cumprod(np.where(np.sum(q[1:] * q[:-1], axis=1) < 0, -1.0, 1.0))
        q[1:] *= flip[:, None]
        d.q[psm] = q
        js = f"/{psm}/measured_js"
        d.joints[psm] = np.stack(
            [np.interp(t_ns, rec.stamps[js], rec.joints[js][:, k]) for k in range(rec.joints[js].shape[1])], axis=1
        )
        jaw = f"/{psm}/jaw/measured_js"
        d.jaw[psm] = (
            np.interp(t_ns, rec.stamps[jaw], rec.joints[jaw][:, 0]) if jaw in rec.joints else np.zeros(len(t_ns))
        )
    d.anchors = [int(np.clip(round((seg[n] - first) * 1e-9 * rate_hz), 0, len(t_ns) - 1)) for n in segment_names]
    return d


def _features(p: dict[str, Array], q: dict[str, Array], jaw: dict[str, Array], ref_q: dict[str, Array]) -> Array:
    cols = []
    for psm in sorted(p):
        qq = q[psm] * np.sign(np.sum(q[psm] * ref_q[psm][0], axis=1, keepdims=True) + 1e-12)  # one hemisphere
        cols += [p[psm] * 1e3, qq * ROT_MM_PER_RAD, jaw[psm][:, None] * JAW_MM_PER_RAD]
    return np.ascontiguousarray(np.concatenate(cols, axis=1), dtype=np.float64)


def _warp(ref: Array, other: Array, ref_anchors: list[int], other_anchors: list[int]) -> list[tuple[int, int]]:
    """The DTW path from ``ref`` to ``other``, stretch by stretch between the anchors (which match)."""
    from dtaidistance import dtw_ndim  # type: ignore[import-untyped]

    cuts_r = [0, *ref_anchors, len(ref) - 1]
    cuts_o = [0, *other_anchors, len(other) - 1]
    path: list[tuple[int, int]] = []
    for (a0, a1), (b0, b1) in zip(itertools.pairwise(cuts_r), itertools.pairwise(cuts_o), strict=True):
        if a1 <= a0 or b1 <= b0:
            path += [(a1, b1)]
            continue
        n, m = a1 - a0 + 1, b1 - b0 + 1
        window = max(abs(n - m) + max(n, m) // 5, 10)  # a Sakoe-Chiba band: no wild warps, bounded memory
        piece = dtw_ndim.warping_path(ref[a0 : a1 + 1], other[b0 : b1 + 1], window=window, use_c=True)
        path += [(a0 + i, b0 + j) for i, j in piece if not path or (a0 + i, b0 + j) != path[-1]]
    return path


def _time_map(path: list[tuple[int, int]], n: int, m: int, window: int) -> Array:
    """The warping path as a monotone map reference sample -> fractional input sample, its steps
    smoothed by a moving average of ``window`` samples (ends held), within [0, m - 1]."""
    acc, cnt = np.zeros(n), np.zeros(n)
    for i, j in path:
        acc[i] += j
        cnt[i] += 1
    filled = cnt > 0
    j_of_i = np.interp(np.arange(n), np.flatnonzero(filled), acc[filled] / cnt[filled])
    if window > 1 and n > window:
        pad = window // 2
        padded = np.concatenate([np.full(pad, j_of_i[0]), j_of_i, np.full(pad, j_of_i[-1])])
        j_of_i = np.convolve(padded, np.ones(window) / window, mode="valid")[:n]
    return np.clip(np.maximum.accumulate(j_of_i), 0.0, m - 1.0)


def _at(x: Array, idx: Array) -> Array:
    """Rows of ``x`` at fractional indices (linear interpolation)."""
    i0 = np.clip(np.floor(idx).astype(int), 0, len(x) - 1)
    i1 = np.minimum(i0 + 1, len(x) - 1)
    f = (idx - i0)[:, None]
    return x[i0] * (1.0 - f) + x[i1] * f


def _at_quat(q: Array, idx: Array, hemisphere: Array) -> Array:
    """Unit quaternions at fractional indices (normalised linear interpolation of neighbours 10 ms
    apart: the same as SLERP to well under a micro-radian), in ``hemisphere``'s half."""
    out = _at(q, idx)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out * np.sign(out @ hemisphere + 1e-12)[:, None]


def consensus(
    recordings: Sequence[Recording],
    psms: Sequence[str] | None = None,
    iterations: int = 2,
    progress: Callable[[str], None] | None = None,
    smooth_s: float = 0.5,
) -> Consensus:
    """The consensus of ``recordings`` (see the module's docstring); at least two, of one task."""
    say = progress or (lambda _m: None)
    if len(recordings) < 2:
        raise DvstearError("a consensus needs at least two recordings")
    tasks = {str((r.metadata.get("task") or {}).get("name", "?")) for r in recordings}
    if len(tasks) > 1:
        raise DvstearError(f"the recordings are of different tasks ({', '.join(sorted(tasks))})")
    common = set.intersection(*({t.split("/")[1] for t in r.poses if t.endswith("/task_cp")} for r in recordings))
    names = tuple(psms) if psms else tuple(sorted(common))
    missing = [p for p in names if p not in common]
    if missing or not names:
        raise DvstearError(f"not every recording has {missing or 'a PSM'} (in all: {sorted(common)})")
    rate = float(np.median([_rate_of(r, p) for r in recordings for p in names]))
    marks = [[str(s["name"]) for s in r.segments] for r in recordings]
    anchors_names = [n for n in marks[0] if all(n in m for m in marks)]
    demos = [_resample(r, names, rate, anchors_names) for r in recordings]
    say(f"{len(demos)} demonstrations at {rate:.0f} Hz, {', '.join(f'{d.t[-1]:.1f} s' for d in demos)}")
    ref_i = int(np.argsort([d.t[-1] for d in demos])[len(demos) // 2])  # the median duration
    ref = demos[ref_i]
    mean_p, mean_q, mean_jaw = dict(ref.p), dict(ref.q), dict(ref.jaw)
    ref_anchors = list(ref.anchors)
    smooth = max(1, round(smooth_s * rate))
    for it in range(max(1, iterations)):
        feats_ref = _features(mean_p, mean_q, mean_jaw, ref.q)
        matched: list[list[tuple[int, int]]] = []
        for k, d in enumerate(demos):
            matched.append(_warp(feats_ref, _features(d.p, d.q, d.jaw, ref.q), ref_anchors, d.anchors))
            say(f"  pass {it + 1}: aligned input {k + 1}/{len(demos)}")
        n = len(feats_ref)
        # each input's warping path as a smooth monotone time map (fractional sample of the input at
        # each reference sample): a raw DTW path steps (one sample matched to several), and averaging
        # along those steps would put stairs into the mean
        maps = [_time_map(path, n, len(d.t), smooth) for path, d in zip(matched, demos, strict=True)]
        new_p, new_q, new_jaw, new_joints, spread = {}, {}, {}, {}, {}
        for psm in names:
            pts = np.stack([_at(d.p[psm], m) for d, m in zip(demos, maps, strict=True)])  # (K, n, 3)
            quats = np.stack([_at_quat(d.q[psm], m, ref.q[psm][0]) for d, m in zip(demos, maps, strict=True)])
            jaws = np.stack([_at(d.jaw[psm][:, None], m)[:, 0] for d, m in zip(demos, maps, strict=True)])
            joints = np.stack([_at(d.joints[psm], m) for d, m in zip(demos, maps, strict=True)])
            P = pts.mean(axis=0)
            Q = np.zeros((n, 4))
            ang = np.zeros(n)
            for i in range(n):
                r = Rotation.from_quat(quats[:, i])
                mean_r = r.mean()
                Q[i] = mean_r.as_quat()
                ang[i] = np.degrees(np.mean((r * mean_r.inv()).magnitude()))
            flip = np.cumprod(np.where(np.sum(Q[1:] * Q[:-1], axis=1) < 0, -1.0, 1.0))
            Q[1:] *= flip[:, None]
            S = np.stack(
                [np.sqrt(np.mean(np.sum((pts - P) ** 2, axis=2), axis=0)) * 1e3, ang, jaws.std(axis=0)], axis=1
            )
            new_p[psm], new_q[psm], new_jaw[psm], new_joints[psm], spread[psm] = (
                P,
                Q,
                jaws.mean(axis=0),
                joints.mean(axis=0),
                S,
            )
        # the inputs' mean time at each reference sample
        t_mean = np.mean([m / rate for m in maps], axis=0)
        mean_p, mean_q, mean_jaw = new_p, new_q, new_jaw
    # the mean timed by the inputs' mean time, resampled uniformly at the inputs' rate
    t_mean = np.maximum.accumulate(t_mean - t_mean[0])
    t_mean += np.arange(n) * 1e-9  # strictly increasing for the interpolation
    grid = np.arange(0.0, t_mean[-1], 1.0 / rate)
    out_T, out_joints, out_jaw, out_spread = {}, {}, {}, {}
    for psm in names:
        T = np.tile(np.eye(4), (len(grid), 1, 1))
        T[:, :3, 3] = np.stack([np.interp(grid, t_mean, mean_p[psm][:, k]) for k in range(3)], axis=1)
        T[:, :3, :3] = Slerp(t_mean, Rotation.from_quat(mean_q[psm]))(grid).as_matrix()
        out_T[psm] = T
        J = new_joints[psm]
        out_joints[psm] = np.stack([np.interp(grid, t_mean, J[:, k]) for k in range(J.shape[1])], axis=1)
        out_jaw[psm] = np.interp(grid, t_mean, mean_jaw[psm])
        out_spread[psm] = np.stack([np.interp(grid, t_mean, spread[psm][:, k]) for k in range(3)], axis=1)
    segs = [(name, float(t_mean[a])) for name, a in zip(anchors_names, ref_anchors, strict=True)]
    jn = {p: list(recordings[ref_i].joint_names.get(f"/{p}/measured_js", [])) for p in names}
    return Consensus(
        rate,
        names,
        out_T,
        out_joints,
        jn,
        out_jaw,
        out_spread,
        segs,
        [str(r.path) for r in recordings],
        [float(d.t[-1]) for d in demos],
    )


def write_consensus(c: Consensus, template: Recording, out: str | Path, start_ns: int | None = None) -> Path:
    """Write ``c`` as a normal recording (the template's metadata, marked as a consensus); the mcap's path."""
    from dvstear.recording.session import bag_path
    from dvstear.recording.writer import RecordingWriter

    path = bag_path(out)
    t0 = int(start_ns if start_ns is not None else template.metadata.get("start_ns", 1_000_000_000))
    meta: dict[str, Any] = dict(template.metadata)
    meta.update(
        start_ns=t0,
        consensus={
            "inputs": c.inputs,
            "durations_s": c.durations_s,
            "rate_hz": c.rate_hz,
            "method": "DTW barycentre averaging on task-frame tips, orientations and jaws; segment marks as anchors",
            "spread_topic": "/PSMx/consensus_spread (position_mm, rotation_deg, jaw_rad)",
        },
    )
    meta.pop("twin", None)  # no single twin run is its truth
    extra = {f"/{p}/consensus_spread": "sensor_msgs/msg/JointState" for p in c.psms}
    w = RecordingWriter(path, c.psms, meta, extra_topics=extra)
    try:
        n = len(next(iter(c.s_T_psm.values())))
        dt = 1e9 / c.rate_hz
        frame = str(template.metadata.get("task_frame") or template.metadata.get("task", {}).get("name") or "task")
        for i in range(n):
            stamp = t0 + round(i * dt)
            for p in c.psms:
                w.write_pose(f"/{p}/task_cp", stamp, c.s_T_psm[p][i], frame)
                names = tuple(c.joint_names.get(p) or [f"joint_{k}" for k in range(c.joints[p].shape[1])])
                w.write_joints(f"/{p}/measured_js", stamp, names, c.joints[p][i])
                w.write_joints(f"/{p}/jaw/measured_js", stamp, ("jaw",), [c.jaw[p][i]])
                w.write_joints(f"/{p}/consensus_spread", stamp, SPREAD_NAMES, c.spread[p][i])
        for name, t in c.segments:
            stamp = t0 + round(t * 1e9)
            w.write_json("/dvstear/segments", stamp, {"name": name, "stamp_ns": stamp})
    finally:
        w.close()
    return path / f"{path.name}.mcap"
