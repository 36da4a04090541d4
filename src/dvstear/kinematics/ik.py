"""Closed-form inverse kinematics of the dVRK PSM (6 joints) with joint limits.

Geometry (modified DH, dVRK PSM + wristed instrument): the shaft passes through the RCM (the
origin); the wrist-pitch axis ``z5`` is perpendicular to the shaft and crosses it at
``p4 = L * z3``; the wrist-yaw axis ``z6`` sits ``a6`` (9.1 mm for the Large Needle Driver) along
``x5``. Hence ``z5`` is perpendicular to both ``z6`` and the tool position ``p6``:
``z5 = +-(z6 x p6)/|z6 x p6|``, then ``x5`` follows, ``p4 = p6 - a6 x5`` gives the shaft and the
insertion, and the remaining angles are read off one joint at a time. Each sign choice (pitch axis,
shaft direction, yaw/pitch branch) is a candidate; candidates outside the joint limits are dropped
and the one nearest ``q_ref`` is returned.

The dVRK files write pi/2 as 1.5708, so the closed form is exact only to ~4e-6 rad for the numbers
in the files; two or three Newton steps on the exact chain polish the result to ~1e-12, so that
``FK(IK(pose)) == pose`` holds to 1e-9 for the model exactly as configured.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from dvstear.errors import KinematicsError, UnreachablePoseError
from dvstear.geometry.transforms import check_transform

if TYPE_CHECKING:
    from dvstear.kinematics.arms import PSMKinematics

Array = NDArray[np.float64]

__all__ = ["IK_TOL_M", "IK_TOL_RAD", "psm_ik", "psm_ik_all", "psm_ik_closest", "psm_ik_near", "psm_ik_track"]

#: Residual below which an IK solution is accepted (metres, radians).
IK_TOL_M = 1e-10
IK_TOL_RAD = 1e-10

_EXPECTED_ALPHA = (np.pi / 2, -np.pi / 2, np.pi / 2, 0.0, -np.pi / 2, -np.pi / 2)
_EXPECTED_TYPE = ("revolute", "revolute", "prismatic", "revolute", "revolute", "revolute")


def _check_structure(psm: PSMKinematics) -> None:
    links = psm.chain.links
    ok = len(links) == 6 and all(lk.convention == "modified" for lk in links)
    if ok:
        ok = all(
            lk.joint_type == t and abs(lk.alpha - a) < 1e-3
            for lk, t, a in zip(links, _EXPECTED_TYPE, _EXPECTED_ALPHA, strict=True)
        )
        ok = ok and all(abs(links[i].a) < 1e-12 for i in range(5))
        ok = ok and all(abs(links[i].d) < 1e-12 for i in (0, 1, 4, 5))
    if not ok:
        raise KinematicsError(
            f"{psm.source}: closed-form IK supports the dVRK PSM with a 3-joint wrist "
            f"(yaw, pitch, insertion, roll, wrist pitch, wrist yaw); this chain differs"
        )


def _wrap_near(value: float, ref: float, lo: float, hi: float) -> float:
    """``value + 2 k pi`` closest to ``ref``, preferring values inside [lo, hi]."""
    base = value + 2.0 * np.pi * np.round((ref - value) / (2.0 * np.pi))
    options = [base + k * 2.0 * np.pi for k in (-2, -1, 0, 1, 2)]
    inside = [v for v in options if lo - 1e-9 <= v <= hi + 1e-9]
    pool = inside or options
    return min(pool, key=lambda v: abs(v - ref))


def _rotation_error(target: Array, current: Array) -> Array:
    """Rotation vector of ``target @ current.T`` (the log map; exact away from pi)."""
    m = target @ current.T
    w = 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    s = float(np.sqrt(w @ w))
    if s < 1e-15:
        return w
    angle = np.arctan2(s, 0.5 * (m[0, 0] + m[1, 1] + m[2, 2] - 1.0))
    if angle > 3.0:  # near pi the skew part is ill-conditioned: let scipy do it
        return Rotation.from_matrix(m).as_rotvec()
    return w * (angle / s)


def _polish(psm: PSMKinematics, q: Array, target: Array, iterations: int = 8) -> tuple[Array, float, float]:
    """Newton steps on the exact chain; returns q and the final (position, angle) residual."""
    tool = psm.tooltip_offset
    q = q.copy()
    for _ in range(iterations):
        jac, cur = psm.chain.jacobian(q, tool)
        e_p = target[:3, 3] - cur[:3, 3]
        e_w = _rotation_error(target[:3, :3], cur[:3, :3])
        if e_p @ e_p < 1e-28 and e_w @ e_w < 1e-28:
            break
        err = np.concatenate([e_p, e_w])
        if abs(np.linalg.det(jac)) > 1e-12:
            q = q + np.linalg.solve(jac, err)
        else:  # at a singularity: least-squares step
            q = q + np.linalg.lstsq(jac, err, rcond=None)[0]
    cur = psm.fk(q)
    res_p = float(np.linalg.norm(target[:3, 3] - cur[:3, 3]))
    res_w = float(np.linalg.norm(_rotation_error(target[:3, :3], cur[:3, :3])))
    return q, res_p, res_w


def _close(psm: PSMKinematics, q: Array, target: Array, tol: float) -> bool:
    cur = psm.fk(q)
    if np.linalg.norm(cur[:3, 3] - target[:3, 3]) > tol:
        return False
    return bool(np.abs(cur[:3, :3] - target[:3, :3]).max() <= tol)


def _candidates(psm: PSMKinematics, target: Array, q_ref: Array, prune: bool = True) -> list[Array]:
    links = psm.chain.links
    lo, hi = psm.chain.lower, psm.chain.upper
    r6 = target[:3, :3] @ psm.tooltip_offset[:3, :3].T  # rotation of the last DH frame
    p6 = target[:3, 3]
    z6, x6 = r6[:, 2], r6[:, 0]
    a6 = links[5].a
    # Shaft length from the RCM to the pitch axis: L = q3 + offset3 + D3 + D4.
    l_offset = links[2].offset + links[2].d + links[3].d
    sin_a5, sin_a6 = np.sin(links[4].alpha), np.sin(links[5].alpha)

    normal = np.cross(z6, p6)
    n_norm = float(np.linalg.norm(normal))
    out: list[Array] = []
    for s5 in (1.0, -1.0):
        if n_norm > 1e-12:
            z5 = s5 * normal / n_norm
        else:
            # z6 points at the RCM: any z5 perpendicular to z6 works; take the reference one.
            ref_frames = psm.chain.frames(q_ref)
            z5 = ref_frames[4][:3, 2] - (ref_frames[4][:3, 2] @ z6) * z6
            z5 = s5 * z5 / max(np.linalg.norm(z5), 1e-300)
        y5 = z6 / (-sin_a6)  # z6 = R5 RotX(alpha6) e_z = -sin(alpha6) y5
        x5 = np.cross(y5, z5)
        x5 /= np.linalg.norm(x5)
        p4 = p6 - a6 * x5
        length = float(np.linalg.norm(p4))
        for s_l in (1.0, -1.0):
            if length > 1e-12:
                z3 = s_l * p4 / length
            else:
                z3 = psm.chain.frames(q_ref)[2][:3, 2]
                z3 = z3 - (z3 @ z5) * z5
                z3 = s_l * z3 / max(np.linalg.norm(z3), 1e-300)
            q3 = s_l * length - l_offset
            # z3 = [c1 s2, -c2, s1 s2] with theta_i = q_i + offset_i (alpha = +-pi/2 structure).
            c2 = -z3[1]
            for s2 in (1.0, -1.0):
                sn2 = s2 * np.sqrt(max(0.0, 1.0 - c2 * c2))
                theta2 = np.arctan2(sn2, c2)
                if abs(sn2) > 1e-12:
                    theta1 = np.arctan2(z3[2] / sn2, z3[0] / sn2)
                else:
                    theta1 = q_ref[0] + links[0].offset
                q = np.zeros(6)
                q[0] = _wrap_near(theta1 - links[0].offset - links[0].theta, q_ref[0], lo[0], hi[0])
                q[1] = _wrap_near(theta2 - links[1].offset - links[1].theta, q_ref[1], lo[1], hi[1])
                q[2] = q3
                if prune and (np.any(q[:3] < lo[:3] - 1e-3) or np.any(q[:3] > hi[:3] + 1e-3)):
                    continue  # shoulder branch outside the limits: skip the wrist
                t3 = links[0].transform(q[0]) @ links[1].transform(q[1]) @ links[2].transform(q[2])
                r3 = t3[:3, :3]
                v = r3.T @ z5 / (-sin_a5)  # z5 = R3 RotZ(theta4) [0, -sin(a5), cos(a5)]
                theta4 = np.arctan2(-v[0], v[1])
                q[3] = _wrap_near(theta4 - links[3].offset - links[3].theta, q_ref[3], lo[3], hi[3])
                t4 = t3 @ links[3].transform(q[3])
                r4 = t4[:3, :3]
                w = r4.T @ x5  # = [c5, cos(a5) s5, sin(a5) s5]
                theta5 = np.arctan2(w[2] / sin_a5, w[0])
                q[4] = _wrap_near(theta5 - links[4].offset - links[4].theta, q_ref[4], lo[4], hi[4])
                r5 = (t4 @ links[4].transform(q[4]))[:3, :3]
                m = r5.T @ x6  # = [c6, cos(a6) s6, sin(a6) s6]
                theta6 = np.arctan2(m[2] / sin_a6, m[0])
                q[5] = _wrap_near(theta6 - links[5].offset - links[5].theta, q_ref[5], lo[5], hi[5])
                out.append(q)
    return out


def psm_ik_all(psm: PSMKinematics, rcm_T_psm: ArrayLike, q_ref: ArrayLike | None = None) -> list[Array]:
    """All distinct joint vectors inside the limits that reach ``rcm_T_psm``, nearest ``q_ref`` first."""
    _check_structure(psm)
    target = check_transform(rcm_T_psm, name="rcm_T_psm")
    if target.ndim != 2:
        raise KinematicsError("psm_ik takes a single 4x4 pose")
    ref = _default_ref(psm) if q_ref is None else psm.chain.check_joints(q_ref)
    scale = _joint_scale(psm)
    good: list[Array] = []
    for q0 in _candidates(psm, target, ref):
        # The closed form is within ~1e-5 of the exact answer: drop branches that are clearly
        # outside the limits or wrong before paying for the Newton polish.
        if not psm.chain.within_limits(q0, tol=1e-3) or not _close(psm, q0, target, 1e-3):
            continue
        q, res_p, res_w = _polish(psm, q0, target)
        if res_p > IK_TOL_M or res_w > IK_TOL_RAD:
            continue
        for alias in _turn_aliases(psm, q):
            if psm.chain.within_limits(alias) and all(np.max(np.abs(alias - g)) > 1e-7 for g in good):
                good.append(alias)
    good.sort(key=lambda q: float(np.sum(((q - ref) / scale) ** 2)))
    return good


def psm_ik(psm: PSMKinematics, rcm_T_psm: ArrayLike, q_ref: ArrayLike | None = None) -> Array:
    """Joint vector (6,) reaching ``rcm_T_psm`` (the tool pose in the RCM frame, metres).

    Parameters
    ----------
    psm : PSMKinematics
        The arm and instrument.
    rcm_T_psm : array_like, shape (4, 4)
        Target pose of the tool frame (``local/measured_cp``).
    q_ref : array_like, shape (6,), optional
        The solution nearest this joint vector is returned (the robot's current joints, usually).
        Default: zero angles at mid insertion.

    Raises
    ------
    UnreachablePoseError
        When no solution is inside the joint limits; the message says which joint limits stop it.
    """
    solutions = psm_ik_all(psm, rcm_T_psm, q_ref)
    if solutions:
        return solutions[0]
    # Explain: solve without limits and report the violations of the nearest raw solution.
    target = check_transform(rcm_T_psm, name="rcm_T_psm")
    ref = _default_ref(psm) if q_ref is None else psm.chain.check_joints(q_ref)
    reasons = []
    for q0 in _candidates(psm, target, ref, prune=False):
        q, res_p, res_w = _polish(psm, q0, target)
        if res_p <= 1e-6 and res_w <= 1e-6:
            reasons.append(psm.chain.limit_violations(q))
    if reasons:
        best = min(reasons, key=len)
        detail = "; ".join(best)
        raise UnreachablePoseError(f"pose out of reach of {psm.name} ({psm.tool.key}): {detail}")
    raise UnreachablePoseError(f"pose out of reach of {psm.name} ({psm.tool.key}): no kinematic solution")


def _turn_aliases(psm: PSMKinematics, q: Array) -> list[Array]:
    """``q`` and its copies with revolute joints shifted by whole turns (the roll spans +-260 deg)."""
    out = [q]
    for i, lk in enumerate(psm.chain.links):
        if lk.joint_type != "revolute" or not np.isfinite(lk.qmax - lk.qmin):
            continue
        extra = []
        for base in out:
            for k in (-2, -1, 1, 2):
                shifted = base.copy()
                shifted[i] += 2.0 * np.pi * k
                if lk.qmin - 1e-9 <= shifted[i] <= lk.qmax + 1e-9:
                    extra.append(shifted)
        out.extend(extra)
    return out


def _default_ref(psm: PSMKinematics) -> Array:
    ref = np.zeros(6)
    ref[2] = 0.5 * (psm.chain.lower[2] + psm.chain.upper[2])
    return ref


def _joint_scale(psm: PSMKinematics) -> Array:
    span = psm.chain.upper - psm.chain.lower
    return np.where(np.isfinite(span) & (span > 0), span, 1.0)


def psm_ik_near(psm: PSMKinematics, rcm_T_psm: ArrayLike, q_near: ArrayLike) -> Array:
    """IK for a pose close to the one at ``q_near`` (trajectory tracking).

    Newton steps from ``q_near``; when they do not converge inside the limits, falls back to the
    closed form (:func:`psm_ik`) seeded with ``q_near``. Same accuracy as :func:`psm_ik`.
    """
    target = check_transform(rcm_T_psm, name="rcm_T_psm")
    q0 = psm.chain.check_joints(q_near)
    q, res_p, res_w = _polish(psm, q0, target, iterations=6)
    if res_p <= IK_TOL_M and res_w <= IK_TOL_RAD and psm.chain.within_limits(q) and np.max(np.abs(q - q0)) < 0.5:
        return q
    return psm_ik(psm, target, q_ref=q0)


def psm_ik_closest(
    psm: PSMKinematics,
    rcm_T_psm: ArrayLike,
    q_ref: ArrayLike | None = None,
    position_unit_m: float = 1e-4,
) -> tuple[Array, float, float]:
    """Joints inside the limits whose tool pose is nearest ``rcm_T_psm``: position first, then orientation.

    Where the pose is reachable this is :func:`psm_ik` (residuals ~1e-10). Where it is not (a wrist
    angle or the insertion beyond its limit), a bounded least-squares on the exact chain weighs
    ``position_unit_m`` of position like one radian of orientation (default: 0.1 mm ~ 1 rad, so the
    position is kept whenever it can be and the orientation gives way). Returns ``(q, position
    residual m, angle residual rad)``.
    """
    from scipy.optimize import least_squares

    target = check_transform(rcm_T_psm, name="rcm_T_psm")
    ref = _default_ref(psm) if q_ref is None else psm.chain.check_joints(q_ref)
    q, res_p, res_w = _polish(psm, ref, target, iterations=6)
    if res_p <= IK_TOL_M and res_w <= IK_TOL_RAD and psm.chain.within_limits(q) and np.max(np.abs(q - ref)) < 0.5:
        return q, 0.0, 0.0  # tracking: a few Newton steps from the last solution
    solutions = psm_ik_all(psm, target, ref)
    if solutions:
        return solutions[0], 0.0, 0.0
    lo = np.where(np.isfinite(psm.chain.lower), psm.chain.lower, -1e3)
    hi = np.where(np.isfinite(psm.chain.upper), psm.chain.upper, 1e3)
    # starts: the last solution, and the unconstrained solution nearest the limits, clipped
    starts = [np.clip(ref, lo, hi)]
    raw = []
    for q0 in _candidates(psm, target, ref, prune=False):
        q1, res_p, res_w = _polish(psm, q0, target)
        if res_p <= 1e-6 and res_w <= 1e-6:
            raw.append(q1)
    if raw:
        nearest = min(raw, key=lambda v: float(np.sum(np.maximum(lo - v, 0) + np.maximum(v - hi, 0))))
        starts.append(np.clip(nearest, lo, hi))
    tool = psm.tooltip_offset

    def residual(q: Array) -> Array:
        cur = psm.chain.fk(q) @ tool
        return np.concatenate(
            [(cur[:3, 3] - target[:3, 3]) / position_unit_m, _rotation_error(target[:3, :3], cur[:3, :3])]
        )

    def jacobian(q: Array) -> Array:
        jac, _ = psm.chain.jacobian(q, tool)
        # d log(R* R^T) / dq ~ -J_w (exact at the solution's neighbourhood; enough for the trust region)
        return np.vstack([jac[:3] / position_unit_m, -jac[3:]])

    best: tuple[float, Array] | None = None
    for x0 in starts:
        # strictly inside the bounds, as the trust-region solver needs
        x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
        sol = least_squares(
            residual, x0, jac=jacobian, bounds=(lo, hi), method="trf", x_scale=_joint_scale(psm), max_nfev=200
        )
        if best is None or sol.cost < best[0]:
            best = (float(sol.cost), sol.x)
    assert best is not None
    q = best[1]
    cur = psm.fk(q)
    return (
        q,
        float(np.linalg.norm(cur[:3, 3] - target[:3, 3])),
        float(np.linalg.norm(_rotation_error(target[:3, :3], cur[:3, :3]))),
    )


def _pose_errors(targets: Array, cur: Array) -> Array:
    """(N, 6): position error and rotation vector of ``target @ cur.T`` for stacks of poses."""
    e_p = targets[:, :3, 3] - cur[:, :3, 3]
    e_w = Rotation.from_matrix(targets[:, :3, :3] @ np.transpose(cur[:, :3, :3], (0, 2, 1))).as_rotvec()
    return np.concatenate([e_p, e_w], axis=1)


def _polish_many(psm: PSMKinematics, q: Array, targets: Array, iterations: int = 8) -> tuple[Array, Array]:
    """:func:`_polish` on stacks: Newton steps for every row at once, with the chain's geometric
    Jacobian of every row from one batched pass over the links (:meth:`DHChain.jacobian_many`).
    Returns q and the final (N, 6) errors; the same steps and accuracy as :func:`_polish`."""
    q = q.copy()
    tool = psm.tooltip_offset
    err = _pose_errors(targets, psm.fk(q))
    for _ in range(iterations):
        active = np.einsum("ij,ij->i", err, err) > 1e-28
        if not active.any():
            break
        qa = q[active]
        jac, cur = psm.chain.jacobian_many(qa, tool)  # (m, 6 rows, 6 joints)
        e = _pose_errors(targets[active], cur)
        try:
            step = np.linalg.solve(jac, e[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:  # a row at a singularity: least squares, row by row
            step = np.stack([np.linalg.lstsq(jac[i], e[i], rcond=None)[0] for i in range(qa.shape[0])])
        q[active] = qa + step
        err = _pose_errors(targets, psm.fk(q))
    return q, err


def psm_ik_track(
    psm: PSMKinematics,
    rcm_T_psm: ArrayLike,
    q_start: ArrayLike | None = None,
    stride: int = 16,
    q_guess: ArrayLike | None = None,
) -> Array:
    """IK along a smooth trajectory of tool poses (N, 4, 4): the (N, 6) joints that
    :func:`psm_ik_near` would find node after node from the previous one, at a fraction of its cost.

    Every ``stride``-th node is solved in order (the first with :func:`psm_ik`, seeded with
    ``q_start``; the others with :func:`psm_ik_near` from the previous anchor); the nodes between
    anchors start from the anchors' joints interpolated and are polished together; any that does not
    converge within the limits near its start is solved in order from its neighbour, as
    :func:`psm_ik_near` would. ``q_guess`` (N, 6), the solution of nearby poses (the same
    trajectory a little moved): every node starts from it, no anchors. Same accuracy as
    :func:`psm_ik`. A pose out of reach raises the error of :func:`psm_ik` with its index in the
    trajectory as ``error.node``.
    """
    targets = np.asarray(rcm_T_psm, dtype=np.float64)
    if targets.ndim != 3 or targets.shape[1:] != (4, 4):
        raise KinematicsError(f"psm_ik_track wants poses of shape (N, 4, 4), got {targets.shape}")
    n = targets.shape[0]
    out = np.empty((n, 6))
    if n == 0:
        return out

    def solve(i: int, near: Array | None, ref: Array | None = None) -> Array:
        try:
            return psm_ik(psm, targets[i], q_ref=ref) if near is None else psm_ik_near(psm, targets[i], near)
        except KinematicsError as exc:
            exc.node = int(i)  # type: ignore[attr-defined]
            raise

    if q_guess is not None:
        guess_all = np.asarray(q_guess, dtype=np.float64)
        if guess_all.shape != (n, 6):
            raise KinematicsError(f"q_guess must have shape ({n}, 6), got {guess_all.shape}")
        done = np.zeros(0, dtype=np.int64)
        rest = np.arange(n)
        guess = guess_all
    else:
        stride = max(1, int(stride))
        done = np.unique(np.r_[np.arange(0, n, stride), n - 1])
        prev: Array | None = None
        for i in done:
            prev = solve(int(i), prev, None if q_start is None else np.asarray(q_start, dtype=np.float64))
            out[i] = prev
        rest = np.setdiff1d(np.arange(n), done)
        guess = np.empty((rest.size, 6))
        for k in range(6):
            guess[:, k] = np.interp(rest, done, out[done, k])
    if rest.size:
        q, err = _polish_many(psm, guess, targets[rest])
        lo, hi = psm.chain.lower, psm.chain.upper
        ok = (
            (np.linalg.norm(err[:, :3], axis=1) <= IK_TOL_M)
            & (np.linalg.norm(err[:, 3:], axis=1) <= IK_TOL_RAD)
            & np.all(q >= lo - 1e-9, axis=1)
            & np.all(q <= hi + 1e-9, axis=1)
            & (np.max(np.abs(q - guess), axis=1) < 0.5)
        )
        out[rest[ok]] = q[ok]
        for j in np.flatnonzero(~ok):  # in order: each from its neighbour before it, already solved
            node = int(rest[j])
            out[node] = solve(node, None, guess[j]) if node == 0 else solve(node, out[node - 1])
    return out
