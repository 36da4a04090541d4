"""Denavit-Hartenberg links and serial chains, with the numbers exactly as the dVRK files write them.

As in cisst's ``robModifiedDH`` (which the dVRK console uses): for a revolute joint
``theta = theta_file + offset + q``; for a prismatic joint ``d = D_file + offset + q``. The modified
(Craig) convention is ``RotX(alpha) @ TransX(a) @ RotZ(theta) @ TransZ(d)``; the standard one is
``RotZ(theta) @ TransZ(d) @ TransX(a) @ RotX(alpha)``. Lengths metres, angles radians.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.errors import ConfigError, KinematicsError

Array = NDArray[np.float64]
JointType = Literal["revolute", "prismatic"]
Convention = Literal["modified", "standard"]

__all__ = ["DHChain", "DHLink", "link_from_config"]


@dataclass(frozen=True)
class DHLink:
    """One DH link and its joint.

    Attributes are as in the dVRK files: ``alpha``, ``a``, ``theta``, ``d`` (rad, m), the joint
    ``offset`` (rad or m), the joint limits ``qmin``/``qmax`` (infinite when the file has none),
    ``mode`` (``"active"`` or ``"passive"``).
    """

    name: str
    alpha: float
    a: float
    theta: float
    d: float
    joint_type: JointType
    offset: float = 0.0
    qmin: float = -np.inf
    qmax: float = np.inf
    mode: str = "active"
    convention: Convention = "modified"

    def transform(self, q: ArrayLike) -> Array:
        """``prev_T_this`` for joint value(s) ``q`` (scalar, or array of shape (N,) -> (N, 4, 4))."""
        if np.ndim(q) == 0:
            return self._transform_scalar(float(q))  # type: ignore[arg-type]
        qa = np.asarray(q, dtype=np.float64)
        if self.joint_type == "revolute":
            theta = self.theta + self.offset + qa
            d = np.full_like(qa, self.d)
        else:
            theta = np.full_like(qa, self.theta)
            d = self.d + self.offset + qa
        ct, st = np.cos(theta), np.sin(theta)
        ca, sa = np.cos(self.alpha), np.sin(self.alpha)
        out = np.zeros((*qa.shape, 4, 4))
        if self.convention == "modified":
            out[..., 0, 0], out[..., 0, 1], out[..., 0, 3] = ct, -st, self.a
            out[..., 1, 0], out[..., 1, 1], out[..., 1, 2], out[..., 1, 3] = st * ca, ct * ca, -sa, -sa * d
            out[..., 2, 0], out[..., 2, 1], out[..., 2, 2], out[..., 2, 3] = st * sa, ct * sa, ca, ca * d
        else:
            out[..., 0, 0], out[..., 0, 1], out[..., 0, 2], out[..., 0, 3] = ct, -st * ca, st * sa, self.a * ct
            out[..., 1, 0], out[..., 1, 1], out[..., 1, 2], out[..., 1, 3] = st, ct * ca, -ct * sa, self.a * st
            out[..., 2, 1], out[..., 2, 2], out[..., 2, 3] = sa, ca, d
        out[..., 3, 3] = 1.0
        return out

    def _transform_scalar(self, q: float) -> Array:
        # Scalar fast path (IK and the 100 Hz loops call this per joint): math instead of numpy.
        if self.joint_type == "revolute":
            theta, d = self.theta + self.offset + q, self.d
        else:
            theta, d = self.theta, self.d + self.offset + q
        if self.convention == "modified":
            return _modified_dh(self.alpha, self.a, theta, d)
        return self.transform(np.array([q]))[0]


def _modified_dh(alpha: float, a: float, theta: float, d: float) -> Array:
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -sa * d],
            [st * sa, ct * sa, ca, ca * d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _number(obj: Mapping[str, Any], key: str, source: str, default: float | None = None) -> float:
    if key not in obj:
        if default is not None:
            return default
        raise ConfigError(f'{source}: missing "{key}"')
    value = obj[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f'{source}: "{key}" must be a number, got {value!r}')
    if not np.isfinite(value):
        raise ConfigError(f'{source}: "{key}" is not finite')
    return float(value)


def link_from_config(obj: Any, source: str, default_name: str, convention: str | None = None) -> DHLink:
    """Parse one link/joint object of a dVRK kinematic, tool or SUJ file."""
    if not isinstance(obj, Mapping):
        raise ConfigError(f"{source}: a DH link must be an object, got {type(obj).__name__}")
    conv = str(obj.get("convention", convention or "modified")).lower()
    if conv not in ("modified", "standard"):
        raise ConfigError(f'{source}: unsupported DH convention "{conv}" (modified or standard)')
    jtype = str(obj.get("type", "")).lower()
    if jtype not in ("revolute", "prismatic"):
        raise ConfigError(f'{source}: joint "type" must be "revolute" or "prismatic", got {obj.get("type")!r}')
    qmin = _number(obj, "qmin", source, -np.inf)
    qmax = _number(obj, "qmax", source, np.inf)
    if qmin > qmax:
        raise ConfigError(f"{source}: qmin {qmin} is larger than qmax {qmax}")
    return DHLink(
        name=str(obj.get("name", default_name)),
        alpha=_number(obj, "alpha", source),
        a=_number(obj, "A", source),
        theta=_number(obj, "theta", source, 0.0),
        d=_number(obj, "D", source),
        joint_type=jtype,  # type: ignore[arg-type]
        offset=_number(obj, "offset", source, 0.0),
        qmin=qmin,
        qmax=qmax,
        mode=str(obj.get("mode", "active")),
        convention=conv,  # type: ignore[arg-type]
    )


class DHChain:
    """A serial chain of DH links: ``base_T_tip = T_1(q_1) @ ... @ T_n(q_n)``."""

    def __init__(self, links: Sequence[DHLink]) -> None:
        self.links: tuple[DHLink, ...] = tuple(links)
        self.lower = np.array([lk.qmin for lk in self.links])
        self.upper = np.array([lk.qmax for lk in self.links])

    def __len__(self) -> int:
        return len(self.links)

    @property
    def joint_names(self) -> list[str]:
        return [lk.name for lk in self.links]

    def check_joints(self, q: ArrayLike, n: int | None = None) -> Array:
        """Validate a joint vector (or a stack (N, n)) and return it as float64."""
        n = len(self.links) if n is None else n
        qa = np.asarray(q, dtype=np.float64)
        if qa.shape[-1:] != (n,):
            raise KinematicsError(
                f"expected {n} joint values ({', '.join(self.joint_names[:n])}), got shape {qa.shape}"
            )
        if not np.isfinite(qa).all():
            raise KinematicsError("joint values contain NaN or infinite values")
        return qa

    def limit_violations(self, q: ArrayLike, tol: float = 1e-9) -> list[str]:
        """Readable descriptions of the joints of ``q`` (one vector) that are outside their limits."""
        qa = self.check_joints(q)
        out = []
        for lk, value in zip(self.links, qa, strict=True):
            if value < lk.qmin - tol or value > lk.qmax + tol:
                unit = "m" if lk.joint_type == "prismatic" else "rad"
                out.append(f"{lk.name} = {value:.6g} {unit} outside [{lk.qmin:.6g}, {lk.qmax:.6g}]")
        return out

    def within_limits(self, q: ArrayLike, tol: float = 1e-9) -> bool:
        qa = self.check_joints(q)
        return bool(np.all(qa >= self.lower - tol) and np.all(qa <= self.upper + tol))

    def frames(self, q: ArrayLike) -> Array:
        """``base_T_i`` for every link i: shape (n, 4, 4) for one q, (N, n, 4, 4) for a stack."""
        qa = self.check_joints(q)
        if self._all_modified:
            return self._modified_frames(qa, every=True) if qa.ndim > 1 else np.array(self._modified_one(qa, True))
        out = np.empty((*qa.shape[:-1], len(self.links), 4, 4))
        acc = np.broadcast_to(np.eye(4), (*qa.shape[:-1], 4, 4))
        values = qa.tolist() if qa.ndim == 1 else None
        for i, lk in enumerate(self.links):
            acc = acc @ lk.transform(values[i] if values is not None else qa[..., i])
            out[..., i, :, :] = acc
        return out

    def fk(self, q: ArrayLike) -> Array:
        """``base_T_tip``: (4, 4) for one joint vector, (N, 4, 4) for a stack of shape (N, n)."""
        qa = self.check_joints(q)
        if qa.ndim == 1 and self._all_modified:
            return np.array(self._modified_one(qa, False)[-1])
        if qa.ndim == 1:
            acc = np.eye(4)
            for lk, value in zip(self.links, qa.tolist(), strict=True):
                acc = acc @ lk.transform(value)
            return acc
        if self._all_modified:
            return self._modified_frames(qa, every=False)
        acc = np.broadcast_to(np.eye(4), (*qa.shape[:-1], 4, 4))
        for i, lk in enumerate(self.links):
            acc = acc @ lk.transform(qa[..., i])
        return np.array(acc)

    @cached_property
    def _all_modified(self) -> bool:
        return all(lk.convention == "modified" for lk in self.links)

    def _modified_one(self, qa: Array, every: bool) -> list[list[list[float]]]:
        """:meth:`_modified_frames` of one joint vector in Python floats: the same operations in the
        same order (equal to the bit: a chain and a stack of one give the same pose), without
        numpy's per-call cost on 3-vectors (IK asks one chain at a time). ``every``: all the frames,
        else the tip's alone (the last of the list)."""
        x0, x1, x2, y0, y1, y2, z0, z1, z2 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        p0 = p1 = p2 = 0.0
        out = []
        last = len(self.links) - 1
        for i, (lk, qi) in enumerate(zip(self.links, qa.tolist(), strict=True)):
            if lk.joint_type == "revolute":
                theta, d = lk.theta + lk.offset + qi, lk.d
            else:
                theta, d = lk.theta, lk.d + lk.offset + qi
            ct, st = math.cos(theta), math.sin(theta)
            ca, sa = math.cos(lk.alpha), math.sin(lk.alpha)
            b0, b1, b2 = y0 * ca + z0 * sa, y1 * ca + z1 * sa, y2 * ca + z2 * sa
            p0, p1, p2 = p0 + lk.a * x0, p1 + lk.a * x1, p2 + lk.a * x2
            x0, x1, x2, y0, y1, y2, z0, z1, z2 = (
                x0 * ct + b0 * st, x1 * ct + b1 * st, x2 * ct + b2 * st,
                b0 * ct - x0 * st, b1 * ct - x1 * st, b2 * ct - x2 * st,
                z0 * ca - y0 * sa, z1 * ca - y1 * sa, z2 * ca - y2 * sa,
            )  # fmt: skip
            p0, p1, p2 = p0 + d * z0, p1 + d * z1, p2 + d * z2
            if every or i == last:
                out.append([[x0, y0, z0, p0], [x1, y1, z1, p1], [x2, y2, z2, p2], [0.0, 0.0, 0.0, 1.0]])
        return out

    def _modified_frames(self, qa: Array, every: bool) -> Array:
        """:meth:`frames` (``every``) or :meth:`fk` of a stack (..., n), modified DH only.

        Each link's product ``base_T_prev @ prev_T_this`` written out by columns of the rotation
        (``x, y, z, p`` of ``base_T_prev``): ``x' = x ct + b st``, ``y' = b ct - x st``,
        ``z' = z ca - y sa``, ``p' = p + a x + d z'`` with ``b = y ca + z sa``. numpy's batched
        matmul of 4x4 stacks is several times slower than these multiply-adds over (N, 3) columns,
        and the twin's physics and the correction's fit ask for thousands of chains at a time.
        """
        lead = qa.shape[:-1]
        x = np.zeros((*lead, 3))
        y, z, p = x.copy(), x.copy(), x.copy()
        x[..., 0], y[..., 1], z[..., 2] = 1.0, 1.0, 1.0
        out = np.zeros((*lead, len(self.links) if every else 1, 4, 4))
        out[..., 3, 3] = 1.0
        for i, lk in enumerate(self.links):
            qi = qa[..., i, None]
            d: Array | float
            if lk.joint_type == "revolute":
                theta, d = lk.theta + lk.offset + qi, lk.d
            else:
                theta, d = np.full_like(qi, lk.theta), lk.d + lk.offset + qi
            ct, st = np.cos(theta), np.sin(theta)
            ca, sa = math.cos(lk.alpha), math.sin(lk.alpha)
            b = y * ca + z * sa
            x, y, z, p = x * ct + b * st, b * ct - x * st, z * ca - y * sa, p + lk.a * x
            p = p + d * z
            if every or i == len(self.links) - 1:
                f = out[..., i if every else 0, :3, :]
                f[..., 0], f[..., 1], f[..., 2], f[..., 3] = x, y, z, p
        return out if every else out[..., 0, :, :]

    def jacobian_many(self, q: ArrayLike, tip_T_point: Array | None = None) -> tuple[Array, Array]:
        """:meth:`jacobian` for a stack of joint vectors (N, n): Jacobians (N, 6, n) in the base
        frame, rows (v, omega), and ``base_T_point`` (N, 4, 4); one batched pass over the links."""
        return self._geometric_jacobian(self.frames(np.atleast_2d(np.asarray(q, dtype=np.float64))), tip_T_point)

    def jacobian(self, q: ArrayLike, tip_T_point: Array | None = None) -> tuple[Array, Array]:
        """Geometric Jacobian (6, n) in the base frame, rows (v, omega), and ``base_T_point``."""
        return self._geometric_jacobian(self.frames(q), tip_T_point)

    def _geometric_jacobian(self, frames: Array, tip_T_point: Array | None) -> tuple[Array, Array]:
        """The Jacobian(s) of :meth:`jacobian` from the link frames (..., n, 4, 4)."""
        base_T_point = frames[..., -1, :, :] if tip_T_point is None else frames[..., -1, :, :] @ tip_T_point
        # Modified DH: joint i moves about/along z of frame i. Standard DH: z of frame i-1.
        refs = np.empty_like(frames)
        for i, lk in enumerate(self.links):
            refs[..., i, :, :] = (
                frames[..., i, :, :]
                if lk.convention == "modified"
                else (frames[..., i - 1, :, :] if i > 0 else np.eye(4))
            )
        z = refs[..., :3, 2]  # (..., n, 3)
        r = base_T_point[..., None, :3, 3] - refs[..., :3, 3]
        # z x r, written out: np.cross is slow on small arrays and this runs in the IK loop
        cross = np.stack(
            [
                z[..., 1] * r[..., 2] - z[..., 2] * r[..., 1],
                z[..., 2] * r[..., 0] - z[..., 0] * r[..., 2],
                z[..., 0] * r[..., 1] - z[..., 1] * r[..., 0],
            ],
            axis=-1,
        )
        revolute = np.array([lk.joint_type == "revolute" for lk in self.links])[:, None]
        jac = np.empty((*frames.shape[:-3], 6, len(self.links)))
        jac[..., :3, :] = np.swapaxes(np.where(revolute, cross, z), -1, -2)
        jac[..., 3:, :] = np.swapaxes(np.where(revolute, z, 0.0), -1, -2)
        return jac, base_T_point
