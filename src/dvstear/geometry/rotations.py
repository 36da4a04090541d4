"""Rotation averaging and quaternion sign handling.

``q`` and ``-q`` are the same rotation. Averaging quaternion components without aligning their
signs first gives a wrong (even zero) mean: a known bug of earlier dV-STEAR code. Here the mean is
Markley's eigenvector method as scipy implements it (:meth:`Rotation.mean`), which is invariant to
sign by construction; the returned quaternion is then sign-aligned to the inputs for continuity.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from dvstear.errors import GeometryError
from dvstear.geometry.transforms import as_transform, transform_from_rotation_translation

Array = NDArray[np.float64]

__all__ = ["align_quaternion_signs", "average_quaternions_xyzw", "average_rotations", "average_transforms"]


def align_quaternion_signs(quats: ArrayLike, reference: ArrayLike | None = None) -> Array:
    """Flip quaternions (N, 4) so that each has a non-negative dot product with ``reference``.

    The component order does not matter as long as ``reference`` uses the same one. Without a
    reference, the first quaternion is used.
    """
    q = np.array(quats, dtype=np.float64, ndmin=2)
    if q.shape[-1] != 4:
        raise GeometryError(f"quaternions must have shape (N, 4), got {q.shape}")
    ref = q[0] if reference is None else np.asarray(reference, dtype=np.float64)
    dots = q @ ref
    return np.where(dots[:, None] < 0.0, -q, q)


def _weights(weights: ArrayLike | None, n: int) -> Array | None:
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != (n,):
        raise GeometryError(f"expected {n} weights, got {w.shape[0]}")
    if not np.isfinite(w).all() or np.any(w < 0.0) or w.sum() <= 0.0:
        raise GeometryError("weights must be finite, non-negative and not all zero")
    return w


def average_quaternions_xyzw(quats_xyzw: ArrayLike, weights: ArrayLike | None = None) -> Array:
    """Weighted mean rotation of quaternions (N, 4) in xyzw order; returns a unit quaternion (4,).

    The result minimises the weighted sum of squared chordal distances (Markley et al. 2007) and is
    sign-aligned with the first input.
    """
    q = np.array(quats_xyzw, dtype=np.float64, ndmin=2)
    if q.shape[-1] != 4 or q.shape[0] == 0:
        raise GeometryError(f"quaternions must have shape (N, 4) with N >= 1, got {q.shape}")
    if not np.isfinite(q).all():
        raise GeometryError("quaternions contain NaN or infinite values")
    w = _weights(weights, q.shape[0])
    mean = Rotation.from_quat(q).mean(weights=w).as_quat()
    return align_quaternion_signs(mean[None, :], q[0])[0]


def average_rotations(rotations: ArrayLike, weights: ArrayLike | None = None) -> Array:
    """Weighted mean of rotation matrices (N, 3, 3) (or the rotation parts of (N, 4, 4))."""
    arr = np.asarray(rotations, dtype=np.float64)
    if arr.shape[-2:] == (4, 4):
        arr = arr[..., :3, :3]
    if arr.ndim != 3 or arr.shape[-2:] != (3, 3):
        raise GeometryError(f"expected rotations of shape (N, 3, 3), got {arr.shape}")
    q = Rotation.from_matrix(arr).as_quat()
    return Rotation.from_quat(average_quaternions_xyzw(q, weights)).as_matrix()


def average_transforms(transforms: ArrayLike, weights: ArrayLike | None = None) -> Array:
    """Weighted mean of rigid transforms (N, 4, 4): mean rotation and weighted mean translation."""
    arr = as_transform(transforms)
    if arr.ndim != 3:
        raise GeometryError(f"expected a stack of transforms (N, 4, 4), got {arr.shape}")
    w = _weights(weights, arr.shape[0])
    rot = average_rotations(arr, w)
    trans = np.average(arr[:, :3, 3], axis=0, weights=w)
    return transform_from_rotation_translation(rot, trans)
