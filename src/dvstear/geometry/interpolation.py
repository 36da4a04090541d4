"""Interpolation of time-stamped poses and joint vectors at arbitrary timestamps.

Time is integer nanoseconds (``stamp_ns``) on one monotonic clock. Rotations are interpolated by
SLERP (scipy's :class:`~scipy.spatial.transform.Slerp`, shortest arc), translations and joint values
linearly. Playback samples a recording by time with these, never by nearest row.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from dvstear.errors import GeometryError
from dvstear.geometry.transforms import check_transform, transform_from_rotation_translation

Array = NDArray[np.float64]
Extrapolate = Literal["raise", "clamp"]

__all__ = ["PoseSeries", "interpolate_pose", "interpolate_vectors"]


def _check_stamps(stamps_ns: ArrayLike) -> NDArray[np.int64]:
    stamps = np.asarray(stamps_ns)
    if stamps.ndim != 1 or stamps.size == 0:
        raise GeometryError(f"stamps must be a non-empty 1-D array, got shape {stamps.shape}")
    if not np.issubdtype(stamps.dtype, np.integer):
        raise GeometryError(f"stamps must be integer nanoseconds, got dtype {stamps.dtype}")
    stamps = stamps.astype(np.int64)
    if stamps.size > 1 and np.any(np.diff(stamps) <= 0):
        bad = int(np.argmax(np.diff(stamps) <= 0))
        raise GeometryError(
            f"stamps must be strictly increasing; sample {bad + 1} ({stamps[bad + 1]} ns) "
            f"does not follow sample {bad} ({stamps[bad]} ns)"
        )
    return stamps


def _segments(
    stamps: NDArray[np.int64], query_ns: ArrayLike, extrapolate: Extrapolate
) -> tuple[NDArray[np.int64], Array, NDArray[np.int64]]:
    """Left index, fraction in [0, 1] and the (clamped) query for each query stamp."""
    q = np.atleast_1d(np.asarray(query_ns)).astype(np.int64)
    lo, hi = stamps[0], stamps[-1]
    outside = (q < lo) | (q > hi)
    if np.any(outside):
        if extrapolate == "raise":
            first = int(q[outside][0])
            raise GeometryError(f"query time {first} ns is outside the series [{int(lo)}, {int(hi)}] ns")
        q = np.clip(q, lo, hi)
    if stamps.size == 1:
        return np.zeros(q.shape, dtype=np.int64), np.zeros(q.shape), q
    idx = np.clip(np.searchsorted(stamps, q, side="right") - 1, 0, stamps.size - 2)
    span = (stamps[idx + 1] - stamps[idx]).astype(np.float64)
    frac = (q - stamps[idx]).astype(np.float64) / span
    return idx, frac, q


def interpolate_vectors(
    stamps_ns: ArrayLike,
    values: ArrayLike,
    query_ns: ArrayLike,
    extrapolate: Extrapolate = "raise",
) -> Array:
    """Linear interpolation of vectors (N, K) (joint positions, jaw angle...) at ``query_ns``.

    Returns an array of shape (M, K) for M query stamps, or (K,) for a scalar query.
    """
    stamps = _check_stamps(stamps_ns)
    vals = np.asarray(values, dtype=np.float64)
    squeeze_k = vals.ndim == 1
    vals = vals.reshape(vals.shape[0], -1)
    if vals.shape[0] != stamps.size:
        raise GeometryError(f"{stamps.size} stamps but {vals.shape[0]} value rows")
    idx, frac, _ = _segments(stamps, query_ns, extrapolate)
    if stamps.size == 1:
        out = np.repeat(vals[:1], idx.size, axis=0)
    else:
        out = vals[idx] * (1.0 - frac[:, None]) + vals[idx + 1] * frac[:, None]
    if squeeze_k:
        out = out[:, 0]
    return out[0] if np.ndim(query_ns) == 0 else out


class PoseSeries:
    """A time-stamped series of rigid transforms ``a_T_b(t)``, sampled at any time.

    Parameters
    ----------
    stamps_ns : array_like of int, shape (N,)
        Strictly increasing timestamps, nanoseconds.
    transforms : array_like, shape (N, 4, 4)
        The poses, each validated as rigid.
    """

    def __init__(self, stamps_ns: ArrayLike, transforms: ArrayLike) -> None:
        self.stamps_ns = _check_stamps(stamps_ns)
        self.transforms = check_transform(transforms, name="pose series")
        if self.transforms.ndim != 3 or self.transforms.shape[0] != self.stamps_ns.size:
            raise GeometryError(f"{self.stamps_ns.size} stamps but transforms of shape {self.transforms.shape}")
        # Seconds relative to the first stamp keep float64 exact for runs of many hours.
        self._t_s = (self.stamps_ns - self.stamps_ns[0]).astype(np.float64) * 1e-9
        rots = Rotation.from_matrix(self.transforms[:, :3, :3])
        self._slerp = Slerp(self._t_s, rots) if self.stamps_ns.size > 1 else None
        self._rot0 = rots

    def __len__(self) -> int:
        return int(self.stamps_ns.size)

    @property
    def start_ns(self) -> int:
        return int(self.stamps_ns[0])

    @property
    def end_ns(self) -> int:
        return int(self.stamps_ns[-1])

    def at(self, query_ns: ArrayLike, extrapolate: Extrapolate = "raise") -> Array:
        """Pose(s) at ``query_ns``: shape (4, 4) for a scalar query, (M, 4, 4) for M queries.

        With ``extrapolate="clamp"`` queries outside the series return its first or last pose;
        with ``"raise"`` (the default) they raise :class:`GeometryError`.
        """
        idx, frac, q = _segments(self.stamps_ns, query_ns, extrapolate)
        trans = self.transforms[:, :3, 3]
        if self._slerp is None:
            rot = np.repeat(self._rot0.as_matrix(), idx.size, axis=0)
            pos = np.repeat(trans, idx.size, axis=0)
        else:
            t_s = (q - self.stamps_ns[0]).astype(np.float64) * 1e-9
            rot = self._slerp(t_s).as_matrix()
            pos = trans[idx] * (1.0 - frac[:, None]) + trans[idx + 1] * frac[:, None]
        out = transform_from_rotation_translation(rot, pos)
        return out[0] if np.ndim(query_ns) == 0 else out


def interpolate_pose(a_T_b_0: ArrayLike, a_T_b_1: ArrayLike, fraction: float) -> Array:
    """Pose a fraction of the way from ``a_T_b_0`` (0.0) to ``a_T_b_1`` (1.0): SLERP + linear."""
    if not 0.0 <= fraction <= 1.0:
        raise GeometryError(f"fraction must be in [0, 1], got {fraction}")
    t0 = check_transform(a_T_b_0, name="a_T_b_0")
    t1 = check_transform(a_T_b_1, name="a_T_b_1")
    rots = Rotation.from_matrix(np.stack([t0[:3, :3], t1[:3, :3]]))
    rot = Slerp([0.0, 1.0], rots)(fraction).as_matrix()
    return transform_from_rotation_translation(rot, (1.0 - fraction) * t0[:3, 3] + fraction * t1[:3, 3])
