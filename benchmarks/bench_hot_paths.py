"""The hot paths the test suite's profile found (issue 29), each against the plain way in the same run.

Every line: the fast path's time, the plain way's (a reference written here the way the code did it
before, or the library call it replaces), the ratio, and that the two agree. Run with `make bench` or
`.venv/bin/python benchmarks/bench_hot_paths.py`.
"""

from __future__ import annotations

import itertools
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation


def _best(fn: Callable[[], Any], repeat: int = 5) -> tuple[float, Any]:
    out, best = None, np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def _line(name: str, fast: float, plain: float, agree: str) -> None:
    print(f"{name:<46} {fast * 1e3:9.2f} ms  plain {plain * 1e3:9.2f} ms  {plain / fast:6.1f}x  {agree}")


def _play_loop(xs: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The play operator sample by sample (how kinematics.correction computed it before the scan)."""
    out = np.zeros_like(xs)
    follower = xs[0].copy()
    for k in range(xs.shape[0]):
        follower = np.clip(follower, xs[k] - b, xs[k] + b)
        out[k] = xs[k] - follower
    return out


def _ransac_plain(hand: np.ndarray, cam: np.ndarray, iterations: int = 300) -> list[float]:
    """hand-eye's sampling loop the way it was: every sample's motions made again, repeats fitted."""
    from dvstear.calibration.handeye import solve_ax_xb
    from dvstear.geometry.rotations import average_transforms
    from dvstear.geometry.transforms import invert

    rng = np.random.default_rng(0)
    meds = []
    for _ in range(iterations):
        sample = sorted(rng.choice(len(hand), size=3, replace=False).tolist())
        pairs = list(itertools.combinations(sample, 2))
        X = solve_ax_xb([invert(hand[a]) @ hand[b] for a, b in pairs], [cam[a] @ invert(cam[b]) for a, b in pairs])
        chain = np.stack([h @ X @ c for h, c in zip(hand, cam, strict=True)])
        Y = average_transforms(chain[sample])
        mm = np.linalg.norm(chain[:, :3, 3] - Y[:3, 3], axis=1) * 1e3
        deg = np.degrees([Rotation.from_matrix(Y[:3, :3].T @ c[:3, :3]).magnitude() for c in chain])
        meds.append(float(np.median(np.hypot(mm / 5.0, deg / 1.5))))
    return meds


def _gaps_plain(P: np.ndarray, a: np.ndarray, ab: np.ndarray, ab2: np.ndarray, wire: Any) -> np.ndarray:
    """The ring-wire gaps the way sim.collision computed them before: 3-vectors on an (n, K, M, 3) grid."""
    from dvstear.sim.collision import _CIRCLE

    circle = np.stack([np.cos(_CIRCLE), np.sin(_CIRCLE), np.zeros_like(_CIRCLE)], axis=1) * wire.ring_major_radius_m
    pts = np.einsum("nij,kj->nki", P[:, :3, :3], circle) + P[:, None, :3, 3]
    ap = pts[:, :, None, :] - a[None, None]
    t = np.clip(np.einsum("nkmj,mj->nkm", ap, ab) / ab2, 0.0, 1.0)
    dist = np.linalg.norm(ap - t[..., None] * ab, axis=3).min(axis=(1, 2))
    return dist - wire.ring_minor_radius_m - wire.wire_radius_m


def _fk_plain(chain: Any, q: np.ndarray) -> np.ndarray:
    """A DH chain's tip the plain way: each link's 4x4 matrix, multiplied in turn."""
    acc = np.broadcast_to(np.eye(4), (*q.shape[:-1], 4, 4))
    for i, lk in enumerate(chain.links):
        acc = acc @ lk.transform(q[..., i] if q.ndim > 1 else float(q[i]))
    return np.array(acc)


def _ring_poses_plain(
    center: np.ndarray, tang: np.ndarray, port: np.ndarray, beta: float, ring: np.ndarray
) -> np.ndarray:
    """The wire chaser's tool poses sample by sample (how sim.expert built them before)."""
    from dvstear.sim.expert import _frame

    poses = np.empty((center.shape[0], 4, 4))
    for i in range(center.shape[0]):
        d = center[i] - port
        d /= np.linalg.norm(d)
        s = 1.0 if d @ tang[i] >= 0 else -1.0
        u = d - (d @ tang[i]) * tang[i]
        u /= np.linalg.norm(u)
        z = s * np.cos(beta) * tang[i] + np.sin(beta) * u
        y = s * tang[i] - np.cos(beta) * z
        pose = _frame(z, y, np.zeros(3))
        pose[:3, 3] = center[i] - pose[:3, :3] @ ring
        poses[i] = pose
    return poses


def main() -> None:
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    rng = np.random.default_rng(0)

    # the correction's play operator over a touch session's joint history (600 samples, 4 joints)
    from dvstear.kinematics.correction import play_operator

    xs = np.cumsum(rng.normal(size=(600, 4)) * 0.01, axis=0)
    b = np.array([0.001, 0.002, 0.004, 0.004])
    fast, a = _best(lambda: play_operator(xs, b))
    plain, c = _best(lambda: _play_loop(xs, b))
    _line("play operator, 600 x 4 (prefix scan)", fast, plain, f"equal: {np.array_equal(a, c)}")

    # hand-eye over 31 poses (the paper's fit set)
    from dvstear.calibration.handeye import hand_eye

    def T(r: np.ndarray, t: np.ndarray) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = Rotation.from_rotvec(r).as_matrix()
        M[:3, 3] = t
        return M

    X = T(rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.02)
    Y = T(rng.normal(size=3), rng.normal(size=3) * 0.1)
    hand = np.stack([T(rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.05) for _ in range(31)])
    noise = [T(rng.normal(size=3) * 0.002, rng.normal(size=3) * 0.0005) for _ in range(31)]
    cam = np.stack([np.linalg.inv(h @ X) @ Y @ n for h, n in zip(hand, noise, strict=True)])
    fast, res = _best(lambda: hand_eye(hand, cam), repeat=3)
    plain, _ = _best(lambda: _ransac_plain(hand, cam), repeat=3)
    err = np.linalg.norm(res.hand_T_cam[:3, 3] - X[:3, 3]) * 1e3
    _line("hand-eye, 31 poses (whole fit / plain sampling)", fast, plain, f"X within {err:.2f} mm")

    # rotation angles of 2000 rotations: atan2 of the skew part and trace against scipy's
    from dvstear.geometry.transforms import is_rigid, rotation_angle

    R = Rotation.random(2000, random_state=1).as_matrix()
    fast, a = _best(lambda: [rotation_angle(r) for r in R])
    plain, c = _best(lambda: [Rotation.from_matrix(r).magnitude() for r in R])
    _line("rotation angle, one at a time x 2000", fast, plain, f"max diff {np.abs(np.subtract(a, c)).max():.1e} rad")

    # one pose's rigidity check (the recorder checks every sample) against the stacked check
    poses = np.tile(np.eye(4), (2000, 1, 1))
    poses[:, :3, :3] = R
    fast, a = _best(lambda: [is_rigid(p) for p in poses])
    plain, c = _best(lambda: [bool(is_rigid(p[None])[0]) for p in poses])
    _line("is_rigid, one pose at a time x 2000", fast, plain, f"equal: {a == c}")

    # a recording's poses and joint states: the writer's CDR against rosbags' serialiser
    from dvstear.recording.topics import JOINTS, POSE
    from dvstear.recording.writer import RecordingWriter

    with tempfile.TemporaryDirectory() as tmp:
        w = RecordingWriter(Path(tmp) / "bag", ("PSM1",), {"start_ns": 1})
        Tt = w.ts.types
        stamps = 1_700_000_000_000_000_000 + np.arange(2000) * 10_000_000
        names = ("outer_yaw", "outer_pitch", "outer_insertion", "outer_roll", "outer_wrist_pitch", "outer_wrist_yaw")
        q = rng.normal(size=(2000, 6))

        def ours() -> list[bytes]:
            return [w._pose_cdr(int(s), p, "ECM") for s, p in zip(stamps, poses, strict=True)] + [
                w._joints_cdr(int(s), names, j) for s, j in zip(stamps, q, strict=True)
            ]

        def theirs() -> list[bytes]:
            from dvstear.geometry.transforms import pq_xyzw_from_transform

            out = []
            for s, p in zip(stamps, poses, strict=True):
                t, qu = pq_xyzw_from_transform(p)
                hdr = Tt["std_msgs/msg/Header"](
                    stamp=Tt["builtin_interfaces/msg/Time"](sec=int(s) // 10**9, nanosec=int(s) % 10**9), frame_id="ECM"
                )
                pose = Tt["geometry_msgs/msg/Pose"](
                    position=Tt["geometry_msgs/msg/Point"](x=t[0], y=t[1], z=t[2]),
                    orientation=Tt["geometry_msgs/msg/Quaternion"](x=qu[0], y=qu[1], z=qu[2], w=qu[3]),
                )
                out.append(bytes(w.ts.serialize_cdr(Tt[POSE](header=hdr, pose=pose), POSE)))
            for s, j in zip(stamps, q, strict=True):
                hdr = Tt["std_msgs/msg/Header"](
                    stamp=Tt["builtin_interfaces/msg/Time"](sec=int(s) // 10**9, nanosec=int(s) % 10**9), frame_id=""
                )
                msg = Tt[JOINTS](header=hdr, name=list(names), position=j, velocity=np.zeros(0), effort=np.zeros(0))
                out.append(bytes(w.ts.serialize_cdr(msg, JOINTS)))
            return out

        fast, a = _best(ours, repeat=3)
        plain, c = _best(theirs, repeat=3)
        _line("2000 poses + 2000 joint states to CDR", fast, plain, f"byte-equal: {a == c}")
        w.close()

    # the twin's messages: 500 ticks at once against one tick at a time
    from dvstear.sim import DVRKTwin

    twin = DVRKTwin(task="wire-chaser", setup="A", seed=0)
    st = twin.epoch_ns + np.arange(500) * 10_000_000
    twin.reported_arms(st[:1], [0])  # plans made
    fast, a = _best(lambda: twin.reported_arms(st, np.arange(500))["PSM1"], repeat=3)
    plain, c = _best(lambda: [twin.reported_arms([s], [k])["PSM1"][0] for k, s in enumerate(st)], repeat=3)
    same = all(np.array_equal(x.measured_cp, y.measured_cp) for x, y in zip(a, c, strict=True))
    _line("twin's PSM1 messages, 500 ticks in one batch", fast, plain, f"equal: {same}")

    # the collision sensor's ring-wire gaps: a chunk of 64 ticks of a novice's run against the wire
    from dvstear.geometry.transforms import invert
    from dvstear.sim.collision import _in_reach, _segments, _surface_gaps
    from dvstear.sim.expert import NOVICE

    novice = DVRKTwin(task="wire-chaser", setup="A", seed=0, performer=NOVICE)
    wire = novice.task.wire_chaser
    phases = novice.run.objects["ring"]
    k = next(i for i, p in enumerate(phases) if p.arm is not None)  # the ring carried along the wire
    ring, t_mid = phases[k], 0.5 * (phases[k].t_s + phases[k + 1].t_s if k + 1 < len(phases) else novice.run.duration_s)
    st = novice.epoch_ns + int(t_mid * 1e9) + np.arange(64) * 10_000_000
    assert ring.arm is not None
    P = invert(novice.setup.cart_T_s) @ novice.true_cart_T_psm_many(ring.arm, st) @ ring.pose
    a_, ab, ab2 = _segments(wire)
    near = _in_reach(P[:, :3, 3], a_, ab, ab2, wire.ring_major_radius_m).any(axis=0)
    args = (P, a_[near], ab[near], ab2[near], wire)
    fast, a = _best(lambda: _surface_gaps(*args), repeat=20)
    plain, c = _best(lambda: _gaps_plain(*args), repeat=20)
    _line(
        f"ring-wire gaps, 64 ticks x {int(near.sum())} segments", fast, plain, f"max diff {np.abs(a - c).max():.1e} m"
    )

    # the wire chaser's tool poses along the wire (a 47 s expert run: 4701 samples)
    from dvstear.sim.expert import PORT, _ring_poses

    wc = twin.task.wire_chaser
    assert wc is not None
    arc, pts = wc.arc_length_m, wc.wire_points_s
    target = np.linspace(0.0, arc[-1], 4701)
    center = np.stack([np.interp(target, arc, pts[:, k]) for k in range(3)], axis=1)
    tang = np.gradient(center, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    ring = np.array([0.0, -0.004, 0.03])
    fast, a = _best(lambda: _ring_poses(center, tang, PORT["PSM1"], 0.3, ring))
    plain, c = _best(lambda: _ring_poses_plain(center, tang, PORT["PSM1"], 0.3, ring), repeat=2)
    _line("wire chaser's tool poses, 4701 samples", fast, plain, f"equal: {np.array_equal(a, c)}")

    # a PSM's DH chain: one joint vector (IK's inner loop) and a stack of 1000 (the twin's physics)
    chain = twin.cart.psm("PSM1").chain
    Q = rng.uniform(-0.5, 0.5, size=(1000, 6)) + np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    fast, a = _best(lambda: [chain.fk(q) for q in Q[:200]])
    plain, c = _best(lambda: [_fk_plain(chain, q) for q in Q[:200]])
    _line(
        "PSM forward kinematics, one at a time x 200", fast, plain, f"max diff {np.abs(np.subtract(a, c)).max():.1e} m"
    )
    fast, a = _best(lambda: chain.fk(Q))
    plain, c = _best(lambda: _fk_plain(chain, Q))
    _line("PSM forward kinematics, a stack of 1000", fast, plain, f"max diff {np.abs(a - c).max():.1e} m")


if __name__ == "__main__":
    main()
