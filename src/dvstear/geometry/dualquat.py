"""Unit dual quaternions for rigid motions.

Hand-written because neither numpy nor scipy provides dual-quaternion algebra; the hand-eye solver
(Daniilidis 1999) works on them. A dual quaternion is ``real + eps * dual`` with ``eps**2 == 0``;
both parts are quaternions in (w, x, y, z) order. For a rigid transform with rotation quaternion
``r`` and translation ``t`` (metres): ``real = r`` and ``dual = 0.5 * (0, t) * r``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from dvstear.errors import GeometryError
from dvstear.geometry.transforms import check_transform, transform_from_rotation_translation

Array = NDArray[np.float64]

__all__ = ["DualQuaternion", "quat_conjugate_wxyz", "quat_multiply_wxyz"]


def quat_multiply_wxyz(p: ArrayLike, q: ArrayLike) -> Array:
    """Hamilton product ``p * q`` of quaternions in (w, x, y, z) order (broadcasts over leading axes)."""
    a = np.asarray(p, dtype=np.float64)
    b = np.asarray(q, dtype=np.float64)
    pw, px, py, pz = np.moveaxis(a, -1, 0)
    qw, qx, qy, qz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate_wxyz(q: ArrayLike) -> Array:
    """Conjugate (w, -x, -y, -z) of quaternion(s) in (w, x, y, z) order."""
    arr = np.array(q, dtype=np.float64)
    arr[..., 1:] *= -1.0
    return arr


@dataclass(frozen=True)
class DualQuaternion:
    """``real + eps * dual``; each part a (4,) quaternion in (w, x, y, z) order."""

    real: Array
    dual: Array

    def __post_init__(self) -> None:
        real = np.asarray(self.real, dtype=np.float64).reshape(4)
        dual = np.asarray(self.dual, dtype=np.float64).reshape(4)
        if not (np.isfinite(real).all() and np.isfinite(dual).all()):
            raise GeometryError("dual quaternion contains NaN or infinite values")
        object.__setattr__(self, "real", real)
        object.__setattr__(self, "dual", dual)

    @classmethod
    def identity(cls) -> DualQuaternion:
        return cls(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(4))

    @classmethod
    def from_transform(cls, a_T_b: ArrayLike) -> DualQuaternion:
        """Unit dual quaternion of the rigid transform ``a_T_b`` (real part with w >= 0)."""
        arr = check_transform(a_T_b, name="a_T_b")
        if arr.ndim != 2:
            raise GeometryError("from_transform takes a single 4x4 transform")
        xyzw = Rotation.from_matrix(arr[:3, :3]).as_quat()
        real = np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]])
        if real[0] < 0.0:
            real = -real
        t_quat = np.array([0.0, *arr[:3, 3]])
        return cls(real, 0.5 * quat_multiply_wxyz(t_quat, real))

    @classmethod
    def from_vector(cls, vec8: ArrayLike) -> DualQuaternion:
        """From 8 numbers ``(real_wxyz, dual_wxyz)``."""
        v = np.asarray(vec8, dtype=np.float64).reshape(8)
        return cls(v[:4], v[4:])

    def as_vector(self) -> Array:
        """The 8 numbers ``(real_wxyz, dual_wxyz)``."""
        return np.concatenate([self.real, self.dual])

    def to_transform(self) -> Array:
        """The rigid transform of this dual quaternion (normalised first)."""
        unit = self.normalized()
        w, x, y, z = unit.real
        rot = Rotation.from_quat([x, y, z, w]).as_matrix()
        t = 2.0 * quat_multiply_wxyz(unit.dual, quat_conjugate_wxyz(unit.real))[1:]
        return transform_from_rotation_translation(rot, t)

    def __mul__(self, other: DualQuaternion) -> DualQuaternion:
        """Product: ``dq(a_T_b) * dq(b_T_c) == dq(a_T_c)`` up to sign."""
        real = quat_multiply_wxyz(self.real, other.real)
        dual = quat_multiply_wxyz(self.real, other.dual) + quat_multiply_wxyz(self.dual, other.real)
        return DualQuaternion(real, dual)

    def conjugate(self) -> DualQuaternion:
        """Quaternion conjugate of both parts; for a unit dual quaternion this is its inverse."""
        return DualQuaternion(quat_conjugate_wxyz(self.real), quat_conjugate_wxyz(self.dual))

    def norm(self) -> tuple[float, float]:
        """Dual number norm ``(|real|, real . dual / |real|)``; ``(1, 0)`` for a unit dual quaternion."""
        n = float(np.linalg.norm(self.real))
        return n, float(self.real @ self.dual) / n

    def normalized(self) -> DualQuaternion:
        """Closest unit dual quaternion: real part unit length, dual part orthogonal to it."""
        n = float(np.linalg.norm(self.real))
        if n < 1e-12:
            raise GeometryError("cannot normalise a dual quaternion with a zero real part")
        real = self.real / n
        dual = self.dual / n
        dual = dual - (real @ dual) * real
        return DualQuaternion(real, dual)

    def is_unit(self, tol: float = 1e-9) -> bool:
        n, d = self.norm()
        return abs(n - 1.0) <= tol and abs(d) <= tol
