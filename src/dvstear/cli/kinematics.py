"""``dvstear kinematics``: check a lab's dVRK configuration (forward and inverse kinematics)."""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from dvstear.cli.common import UsageError, format_pose, parse_numbers, parse_pose, pose_dict, print_json
from dvstear.errors import ConfigError, KinematicsError, UnreachablePoseError
from dvstear.kinematics.arms import ECMKinematics, PSMKinematics, SUJArm
from dvstear.kinematics.config import ARM_ALIASES, load_arm, load_psm, load_suj, packaged_arm_names

#: Joint names used by dVRK releases up to 2.2 (``outer_yaw`` ... ``outer_wrist_yaw``), accepted in
#: CSV headers: the ``outer_`` prefix is dropped.
_OLD_PREFIX = "outer_"


def _current_name(header: str) -> str:
    return header[len(_OLD_PREFIX) :] if header.startswith(_OLD_PREFIX) else header


Model = PSMKinematics | ECMKinematics | SUJArm


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("kinematics", help="forward/inverse kinematics of dVRK arms from their config files")
    ksub = parser.add_subparsers(dest="kin_command", required=True, metavar="{fk,ik,arms}")

    def arm_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--arm", required=True, help="arm file path, packaged arm name or alias (see `arms`)")
        p.add_argument("--tool", help="instrument NAME:MODEL[VERSION], overriding the arm file's tool")
        p.add_argument("--suj-arm", help="with a setup-joint file as --arm: which arm (ECM, PSM1, ...)")
        p.add_argument("--json", action="store_true", help="machine-readable output")

    fk = ksub.add_parser("fk", help="tool frame in the arm's base frame for joint values")
    arm_options(fk)
    group = fk.add_mutually_exclusive_group(required=True)
    group.add_argument("--joints", help="comma-separated joint values (rad, m), in the file's joint order")
    group.add_argument("--joints-file", type=Path, help="CSV with header q1..qN or the dVRK joint names")
    fk.add_argument(
        "--outside-limits",
        action="store_true",
        help="compute poses for joints outside the arm file's limits too (flagged in the output) instead of refusing",
    )
    fk.set_defaults(func=run_fk)

    ik = ksub.add_parser("ik", help="PSM joint values for a tool pose in the RCM frame")
    arm_options(ik)
    ik.add_argument("--pose", required=True, help="x,y,z,qx,qy,qz,qw (m, quaternion xyzw) or 16 numbers of a 4x4")
    ik.add_argument("--seed", help="joint values near which to choose the solution (default: home)")
    ik.set_defaults(func=run_ik)

    arms = ksub.add_parser("arms", help="list the packaged arm files and aliases")
    arms.set_defaults(func=run_arms)


def _model(args: argparse.Namespace) -> Model:
    if args.suj_arm:
        return load_suj(args.arm)[args.suj_arm]
    if args.tool:
        return load_psm(args.arm, tool=args.tool)
    return load_arm(args.arm)


def _names(model: Model) -> list[str]:
    return model.joint_names


def _n_joints(model: Model) -> int:
    return model.n_active if isinstance(model, SUJArm) else model.n_joints


def _read_joint_rows(path: Path, model: Model) -> list[np.ndarray]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from exc
    reader = csv.reader(line for line in text.splitlines() if line.strip() and not line.startswith("#"))
    rows = list(reader)
    if not rows:
        raise ConfigError(f"{path}: empty CSV file")
    n = _n_joints(model)
    header = [h.strip() for h in rows[0]]
    positional = [f"q{i + 1}" for i in range(n)]
    names = _names(model)
    normalised = [_current_name(h) for h in header]
    if normalised[:n] == positional or set(positional) <= set(normalised):
        columns = [normalised.index(c) for c in positional]
    elif set(names) <= set(normalised):
        columns = [normalised.index(c) for c in names]
    else:
        raise ConfigError(f"{path}: header must be {','.join(positional)} or {','.join(names)}; got {','.join(header)}")
    out = []
    for line_no, row in enumerate(rows[1:], start=2):
        try:
            values = np.array([float(row[c]) for c in columns])
        except (ValueError, IndexError):
            raise ConfigError(f"{path}, line {line_no}: expected {n} numbers") from None
        if not np.isfinite(values).all():
            raise ConfigError(f"{path}, line {line_no}: joint values must be finite")
        out.append(values)
    return out


def run_fk(args: argparse.Namespace) -> int:
    model = _model(args)
    n = _n_joints(model)
    if args.joints is not None:
        configs = [parse_numbers(args.joints, "--joints")]
        if configs[0].size != n:
            raise UsageError(
                f"--joints: {model.name} has {n} joints ({', '.join(_names(model))}), got {configs[0].size}"
            )
    else:
        configs = _read_joint_rows(args.joints_file, model)
    chain = model.chain
    active = [i for i, lk in enumerate(chain.links) if lk.mode != "passive"] if isinstance(model, SUJArm) else None
    for k, q in enumerate(configs):
        full = q
        if active is not None:
            full = np.zeros(len(chain.links))
            full[active] = q
        outside = chain.limit_violations(full)
        if outside and not args.outside_limits:
            where = f"row {k + 1}: " if len(configs) > 1 else ""
            raise KinematicsError(
                f"{where}{model.name}: {'; '.join(outside)} (the arm file's joint limits; radians and metres). "
                "Give --outside-limits to compute the pose anyway"
            )
        pose = model.fk(q)
        if args.json:
            print_json(pose_dict(pose) | ({"outside_limits": outside} if outside else {}))
        else:
            joints = ", ".join(f"{name}={v:.6g}" for name, v in zip(_names(model), q, strict=True))
            frame = "cart_T_rcm" if isinstance(model, SUJArm) else "base_T_tool"
            print(format_pose(pose, f"{model.name} [{joints}]: {frame}"))
            if outside:
                print("  OUTSIDE THE JOINT LIMITS: " + "; ".join(outside))
    return 0


def run_ik(args: argparse.Namespace) -> int:
    model = _model(args)
    if not isinstance(model, PSMKinematics):
        raise UsageError("kinematics ik supports PSM arm files only")
    pose = parse_pose(args.pose)
    seed = None
    if args.seed:
        seed = parse_numbers(args.seed, "--seed")
        if seed.size != model.n_joints:
            raise UsageError(f"--seed: expected {model.n_joints} values, got {seed.size}")
    try:
        q = model.ik(pose, q_ref=seed)
    except UnreachablePoseError as exc:
        values = parse_numbers(args.pose, "--pose")
        if values.size == 7:  # x, y, z and a quaternion: was it w, x, y, z?
            swapped = ",".join(repr(float(v)) for v in (*values[:3], *values[4:], values[3]))
            try:
                model.ik(parse_pose(swapped), q_ref=seed)
            except UnreachablePoseError:
                raise exc from None
            raise UsageError(
                f"{exc}; read as x, y, z, qw, qx, qy, qz the pose is within reach: the quaternion looks like "
                f"w, x, y, z order; --pose takes qx, qy, qz, qw (ROS's order): --pose {swapped}"
            ) from None
        raise
    if args.json:
        print_json({"joints": q.tolist(), "names": model.joint_names})
    else:
        for name, value, link in zip(model.joint_names, q, model.chain.links, strict=True):
            unit = "m" if link.joint_type == "prismatic" else "rad"
            print(f"{name:>12s} = {value: .9f} {unit}")
    return 0


def run_arms(args: argparse.Namespace) -> int:
    print("aliases:")
    for alias, stem in sorted(ARM_ALIASES.items()):
        print(f"  {alias:18s} {stem}")
    print("packaged arm files:")
    for stem in packaged_arm_names():
        print(f"  {stem}")
    sys.stdout.flush()
    return 0
