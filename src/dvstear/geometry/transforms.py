"""Rigid transforms as 4x4 homogeneous matrices.

Convention (see ``shared/reference/system.md``): ``a_T_b`` maps the coordinates of a point in frame
``b`` into frame ``a``: ``p_a = a_T_b @ p_b``. Chains are written as explicit ``@`` products whose
inner letters cancel. All functions accept a single transform of shape (4, 4) or a stack of shape
(N, 4, 4) unless stated otherwise. Lengths are metres, angles radians.

Quaternions always carry their component order in their name: ``quat_xyzw`` (ROS, scipy) or
``quat_wxyz`` (Eigen, many papers). Conversions are named ``<target>_from_<source>``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from dvstear.errors import GeometryError

#: Default tolerance on ``R^T R - I`` (max abs element) and on the last row when validating a
#: transform. Poses that come from a robot as float32 or through a 4-decimal JSON file are
#: orthonormal only to about 1e-6, so the default accepts that and rejects anything worse.
RIGID_TOL = 1e-6

Array = NDArray[np.float64]

__all__ = [
    "RIGID_TOL",
    "as_transform",
    "check_transform",
    "compose",
    "invert",
    "is_rigid",
    "pose_fields_from_transform",
    "pq_xyzw_from_transform",
    "quat_wxyz_from_xyzw",
    "quat_xyzw_from_wxyz",
    "rotation_angle",
    "rotation_angle_between",
    "transform_error",
    "transform_from_pose_msg",
    "transform_from_pq_wxyz",
    "transform_from_pq_xyzw",
    "transform_from_rotation_translation",
    "transform_points",
    "translation_transform",
]


def as_transform(a_T_b: ArrayLike) -> Array:
    """Return ``a_T_b`` as a float64 array of shape (..., 4, 4), without validating rigidity."""
    arr = np.asarray(a_T_b, dtype=np.float64)
    if arr.shape[-2:] != (4, 4):
        raise GeometryError(f"expected a 4x4 transform (or a stack of them), got shape {arr.shape}")
    return arr


def _rigidity_defect(arr: Array) -> tuple[Array, Array, Array]:
    """Per-transform orthonormality defect, last-row defect and determinant."""
    rot = arr[..., :3, :3]
    eye = np.eye(3)
    ortho = np.abs(np.swapaxes(rot, -1, -2) @ rot - eye).max(axis=(-2, -1))
    last = np.abs(arr[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    det = np.linalg.det(rot)
    return ortho, last, det


def _is_rigid_one(arr: Array, tol: float) -> bool:
    """:func:`is_rigid` of one 4x4 in floats: the same defects (columns' dot products against the
    identity, the last row, the determinant) without numpy's per-call overhead, which was most of
    the recorder's time per sample (several hundred poses a second are checked)."""
    if not np.isfinite(arr).all():
        return False
    m = arr.tolist()
    c0 = (m[0][0], m[1][0], m[2][0])
    c1 = (m[0][1], m[1][1], m[2][1])
    c2 = (m[0][2], m[1][2], m[2][2])

    def dot(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    ortho = max(
        abs(dot(c0, c0) - 1.0), abs(dot(c1, c1) - 1.0), abs(dot(c2, c2) - 1.0),
        abs(dot(c0, c1)), abs(dot(c0, c2)), abs(dot(c1, c2)),
    )  # fmt: skip
    last = max(abs(m[3][0]), abs(m[3][1]), abs(m[3][2]), abs(m[3][3] - 1.0))
    det = dot(c0, (c1[1] * c2[2] - c1[2] * c2[1], c1[2] * c2[0] - c1[0] * c2[2], c1[0] * c2[1] - c1[1] * c2[0]))
    return ortho <= tol and last <= tol and det > 0.0


def is_rigid(a_T_b: ArrayLike, tol: float = RIGID_TOL) -> bool | NDArray[np.bool_]:
    """Whether ``a_T_b`` is a finite proper rigid transform within ``tol``.

    Returns a bool for one transform, a boolean array of shape (N,) for a stack.
    """
    arr = as_transform(a_T_b)
    if arr.ndim == 2:
        return _is_rigid_one(arr, tol)
    finite = np.isfinite(arr).all(axis=(-2, -1))
    with np.errstate(invalid="ignore"):
        ortho, last, det = _rigidity_defect(np.where(np.isfinite(arr), arr, 0.0))
    ok = finite & (ortho <= tol) & (last <= tol) & (det > 0.0)
    if ok.ndim == 0:
        return bool(ok)
    return ok


def check_transform(a_T_b: ArrayLike, tol: float = RIGID_TOL, name: str = "transform") -> Array:
    """Validate a rigid transform and return it as a clean float64 array.

    Parameters
    ----------
    a_T_b : array_like, shape (4, 4) or (N, 4, 4)
        Homogeneous transform(s), translation in metres.
    tol : float
        Largest accepted absolute deviation of ``R^T R`` from the identity and of the last row
        from ``[0, 0, 0, 1]``.
    name : str
        Used in the error message (for example ``"ecm_T_psm"``).

    Returns
    -------
    numpy.ndarray
        The same transform(s); the last row is set exactly to ``[0, 0, 0, 1]``.

    Raises
    ------
    GeometryError
        On a wrong shape, a non-finite element, a non-orthonormal or reflecting rotation.
    """
    arr = as_transform(a_T_b).copy()
    if arr.ndim == 2 and _is_rigid_one(arr, tol):  # the common case, cheaply; the defects say why not
        arr[3, :] = (0.0, 0.0, 0.0, 1.0)
        return arr
    if not np.isfinite(arr).all():
        raise GeometryError(f"{name} contains NaN or infinite values")
    ortho, last, det = _rigidity_defect(arr)
    if np.any(last > tol):
        raise GeometryError(f"{name} is not homogeneous: last row deviates from [0, 0, 0, 1] by {np.max(last):.3g}")
    if np.any(ortho > tol):
        raise GeometryError(
            f"{name} is not rigid: rotation part deviates from orthonormal by {np.max(ortho):.3g} (tolerance {tol:.3g})"
        )
    if np.any(det <= 0.0):
        raise GeometryError(f"{name} is a reflection (det(R) = {np.min(det):.3g}), not a rotation")
    arr[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return arr


def transform_from_rotation_translation(rotation: ArrayLike, translation: ArrayLike) -> Array:
    """Build ``a_T_b`` from a rotation matrix (..., 3, 3) and a translation (..., 3) in metres."""
    rot = np.asarray(rotation, dtype=np.float64)
    trans = np.asarray(translation, dtype=np.float64)
    if rot.shape[-2:] != (3, 3) or trans.shape[-1] != 3:
        raise GeometryError(f"expected (...,3,3) and (...,3), got {rot.shape} and {trans.shape}")
    batch = np.broadcast_shapes(rot.shape[:-2], trans.shape[:-1])
    out = np.zeros((*batch, 4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = trans
    out[..., 3, 3] = 1.0
    return out


def translation_transform(translation: ArrayLike) -> Array:
    """A pure translation (metres)."""
    trans = np.asarray(translation, dtype=np.float64)
    return transform_from_rotation_translation(np.broadcast_to(np.eye(3), (*trans.shape[:-1], 3, 3)), trans)


def invert(a_T_b: ArrayLike) -> Array:
    """Return ``b_T_a = inv(a_T_b)`` using the rigid-transform closed form (R^T, -R^T t)."""
    arr = as_transform(a_T_b)
    rot_t = np.swapaxes(arr[..., :3, :3], -1, -2)
    out = np.zeros_like(arr)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -(rot_t @ arr[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def compose(*transforms: ArrayLike) -> Array:
    """Product of a chain, left to right: ``compose(a_T_b, b_T_c) == a_T_c``."""
    if not transforms:
        return np.eye(4)
    out = as_transform(transforms[0])
    for item in transforms[1:]:
        out = out @ as_transform(item)
    return out


def transform_points(a_T_b: ArrayLike, p_b: ArrayLike) -> Array:
    """Map points ``p_b`` of shape (N, 3) (or (3,)) from frame ``b`` into frame ``a``."""
    arr = as_transform(a_T_b)
    pts = np.asarray(p_b, dtype=np.float64)
    rot, trans = arr[..., :3, :3], arr[..., :3, 3]
    if arr.ndim == 2:
        return pts @ rot.T + trans
    return np.einsum("...ij,...j->...i", rot, pts) + trans


# --- quaternions ---------------------------------------------------------------------------


def quat_wxyz_from_xyzw(quat_xyzw: ArrayLike) -> Array:
    """Reorder quaternion(s) from (x, y, z, w) to (w, x, y, z)."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def quat_xyzw_from_wxyz(quat_wxyz: ArrayLike) -> Array:
    """Reorder quaternion(s) from (w, x, y, z) to (x, y, z, w)."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def _check_quat(q: Array, name: str) -> Array:
    if q.shape[-1] != 4:
        raise GeometryError(f"{name} must have 4 components, got shape {q.shape}")
    if not np.isfinite(q).all():
        raise GeometryError(f"{name} contains NaN or infinite values")
    norm = np.linalg.norm(q, axis=-1)
    if np.any(norm < 1e-12):
        raise GeometryError(f"{name} has zero norm")
    return q


def transform_from_pq_xyzw(translation: ArrayLike, quat_xyzw: ArrayLike) -> Array:
    """Build ``a_T_b`` from a translation (metres) and a quaternion in (x, y, z, w) order.

    The quaternion is normalised; a zero or non-finite quaternion raises :class:`GeometryError`.
    """
    q = _check_quat(np.asarray(quat_xyzw, dtype=np.float64), "quat_xyzw")
    t = np.asarray(translation, dtype=np.float64)
    if not np.isfinite(t).all():
        raise GeometryError("translation contains NaN or infinite values")
    rot = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(*q.shape[:-1], 3, 3)
    return transform_from_rotation_translation(rot, t)


def transform_from_pq_wxyz(translation: ArrayLike, quat_wxyz: ArrayLike) -> Array:
    """Build ``a_T_b`` from a translation (metres) and a quaternion in (w, x, y, z) order."""
    return transform_from_pq_xyzw(translation, quat_xyzw_from_wxyz(quat_wxyz))


def _quat_xyzw_shepperd(R: Array) -> Array:
    """The unit quaternion (x, y, z, w) of a rotation matrix, by the largest of the four pivots."""
    m00, m01, m02 = float(R[0, 0]), float(R[0, 1]), float(R[0, 2])
    m10, m11, m12 = float(R[1, 0]), float(R[1, 1]), float(R[1, 2])
    m20, m21, m22 = float(R[2, 0]), float(R[2, 1]), float(R[2, 2])
    tr = m00 + m11 + m22
    if tr >= m00 and tr >= m11 and tr >= m22:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q = 0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s
    elif m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 0.0))
        q = (m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 0.0))
        q = (m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s
    n = math.hypot(*q)  # (numpy's norm costs more than the rest on one quaternion)
    return np.array([q[0] / n, q[1] / n, q[2] / n, q[3] / n])


def pq_xyzw_from_transform(a_T_b: ArrayLike, canonical: bool = True) -> tuple[Array, Array]:
    """Split ``a_T_b`` into (translation in metres, quaternion xyzw).

    With ``canonical`` the quaternion has ``w >= 0`` (q and -q are the same rotation).
    """
    arr = as_transform(a_T_b)
    if arr.ndim == 2:
        # one pose (the recorder writes several hundred a second): scipy's Rotation costs ~60 us
        # per call in object set-up alone; Shepperd's method on the (rigid, checked) matrix is the
        # same quaternion in a few us (tests/geometry compare the two)
        q = _quat_xyzw_shepperd(arr[:3, :3])
    else:
        rot = arr[..., :3, :3].reshape(-1, 3, 3)
        q = Rotation.from_matrix(rot).as_quat().reshape(*arr.shape[:-2], 4)
    if canonical:
        q = np.where(q[..., 3:4] < 0.0, -q, q)
    return arr[..., :3, 3].copy(), q


# --- ROS pose fields -----------------------------------------------------------------------


def _field(obj: Any, key: str) -> Any:
    if isinstance(obj, Mapping):
        return obj[key]
    return getattr(obj, key)


def transform_from_pose_msg(pose: Any) -> Array:
    """Transform from a ROS ``geometry_msgs/Pose`` (or ``PoseStamped``, ``Transform``).

    Accepts a message object (rospy, rclpy, rosbags) or the equivalent nested dict
    ``{"position": {"x", "y", "z"}, "orientation": {"x", "y", "z", "w"}}``. A ``Transform``'s
    ``translation``/``rotation`` fields and a stamped message's ``pose``/``transform`` field are
    recognised too.
    """
    try:
        for wrapper in ("pose", "transform"):
            if (isinstance(pose, Mapping) and wrapper in pose) or (
                not isinstance(pose, Mapping) and hasattr(pose, wrapper)
            ):
                pose = _field(pose, wrapper)
                break
        if (isinstance(pose, Mapping) and "translation" in pose) or hasattr(pose, "translation"):
            pos, ori = _field(pose, "translation"), _field(pose, "rotation")
        else:
            pos, ori = _field(pose, "position"), _field(pose, "orientation")
        t = [float(_field(pos, k)) for k in "xyz"]
        q = [float(_field(ori, k)) for k in "xyzw"]
    except (KeyError, AttributeError, TypeError, ValueError) as exc:
        raise GeometryError(f"not a pose message: missing or invalid field {exc}") from exc
    return transform_from_pq_xyzw(t, q)


def pose_fields_from_transform(a_T_b: ArrayLike) -> dict[str, dict[str, float]]:
    """ROS ``geometry_msgs/Pose`` fields as a nested dict, from a single transform."""
    t, q = pq_xyzw_from_transform(check_transform(a_T_b))
    return {
        "position": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
        "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
    }


# --- distances -----------------------------------------------------------------------------


def _rotation_part(x: ArrayLike) -> Array:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape[-2:] == (4, 4):
        return arr[..., :3, :3]
    if arr.shape[-2:] == (3, 3):
        return arr
    raise GeometryError(f"expected rotation (3x3) or transform (4x4), got shape {arr.shape}")


def rotation_angle(rotation: ArrayLike) -> Array | float:
    """Rotation angle in radians, in [0, pi], of a rotation matrix or transform (or a stack).

    ``atan2(2 sin, 2 cos)`` from the skew part and the trace: accurate at small angles (unlike
    ``arccos`` of the trace) and near pi, and without scipy's per-call checks (an eighth of the cost of
    ``Rotation.from_matrix(...).magnitude()``, which it equals to 1e-15 rad on rotation matrices).
    """
    rot = _rotation_part(rotation)
    r = rot.reshape(-1, 3, 3)
    two_sin = np.sqrt((r[:, 2, 1] - r[:, 1, 2]) ** 2 + (r[:, 0, 2] - r[:, 2, 0]) ** 2 + (r[:, 1, 0] - r[:, 0, 1]) ** 2)
    two_cos = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2] - 1.0
    mags = np.arctan2(two_sin, two_cos)
    return float(mags[0]) if rot.ndim == 2 else mags.reshape(rot.shape[:-2])


def rotation_angle_between(a_R_b: ArrayLike, a_R_c: ArrayLike) -> Array | float:
    """Angle in radians of the relative rotation ``inv(a_R_b) @ a_R_c`` (0 for equal rotations).

    Works on 3x3 rotations or 4x4 transforms (translation ignored), single or stacked; accurate for
    small angles (:func:`rotation_angle`).
    """
    rb, rc = _rotation_part(a_R_b), _rotation_part(a_R_c)
    return rotation_angle(np.swapaxes(rb, -1, -2) @ rc)


def transform_error(a_T_b: ArrayLike, a_T_c: ArrayLike) -> tuple[Array | float, Array | float]:
    """(translation distance in metres, rotation angle in radians) between two poses of the same frame."""
    tb, tc = as_transform(a_T_b), as_transform(a_T_c)
    dist = np.linalg.norm(tb[..., :3, 3] - tc[..., :3, 3], axis=-1)
    ang = rotation_angle_between(tb, tc)
    if np.ndim(dist) == 0:
        return float(dist), float(ang)
    return dist, ang
