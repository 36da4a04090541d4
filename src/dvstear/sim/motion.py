"""Smooth motion primitives for the scripted performers: minimum-jerk keyframes in the task frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

Array = NDArray[np.float64]

__all__ = ["Key", "min_jerk", "sample_keys", "smooth_noise"]


def min_jerk(tau: Array) -> Array:
    """Minimum-jerk time scaling s(tau), tau in [0, 1] (Flash and Hogan 1985)."""
    t = np.clip(tau, 0.0, 1.0)
    return np.clip(t**3 * (10.0 - 15.0 * t + 6.0 * t * t), 0.0, 1.0)


@dataclass(frozen=True)
class Key:
    """The tool at time ``t_s``: pose ``s_T_psm`` and jaw angle (rad). Motion stops at each key."""

    t_s: float
    s_T_psm: Array
    jaw: float


def sample_keys(keys: list[Key], t_s: Array) -> tuple[Array, Array]:
    """Poses (N, 4, 4) and jaw angles (N,) at times ``t_s``: minimum-jerk between consecutive keys."""
    times = np.array([k.t_s for k in keys])
    if np.any(np.diff(times) <= 0):
        raise ValueError("keyframe times must increase")
    t = np.clip(np.asarray(t_s, dtype=np.float64), times[0], times[-1])
    idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(keys) - 2)
    tau = (t - times[idx]) / (times[idx + 1] - times[idx])
    s = min_jerk(tau)
    poses = np.empty((t.size, 4, 4))
    jaw = np.empty(t.size)
    for i in np.unique(idx):
        sel = idx == i
        a, b = keys[i], keys[i + 1]
        rots = Rotation.from_matrix(np.stack([a.s_T_psm[:3, :3], b.s_T_psm[:3, :3]]))
        poses[sel, :3, :3] = Slerp([0.0, 1.0], rots)(s[sel]).as_matrix()
        poses[sel, :3, 3] = a.s_T_psm[:3, 3] + s[sel, None] * (b.s_T_psm[:3, 3] - a.s_T_psm[:3, 3])
        jaw[sel] = a.jaw + s[sel] * (b.jaw - a.jaw)
    poses[:, 3, :] = (0.0, 0.0, 0.0, 1.0)
    return poses, jaw


def smooth_noise(rng: np.random.Generator, t_s: Array, amplitude: float, bandwidth_hz: float, dims: int = 3) -> Array:
    """Band-limited random motion (N, dims): a sum of random sinusoids below ``bandwidth_hz``."""
    out = np.zeros((t_s.size, dims))
    if amplitude <= 0:
        return out
    n = 6
    freqs = rng.uniform(0.1, bandwidth_hz, size=(n, dims))
    phases = rng.uniform(0.0, 2 * np.pi, size=(n, dims))
    for k in range(n):
        out += np.sin(2 * np.pi * freqs[k] * t_s[:, None] + phases[k])
    return amplitude * out / np.sqrt(n / 2.0)
