"""``dvstear demo``: the main job on the simulated twin.

By default the end-to-end AR demonstration (:mod:`dvstear.eval.end_to_end`): calibrate, record the
expert in setup A, replay the ghosts over setup B's live video, measure them against ground truth.
``--walkthrough`` prints the tour of the foundations instead (kinematics, the twin, the collision circuit).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dvstear.cli.common import add_errors_option
from dvstear.geometry import FrameGraph, invert, transform_error
from dvstear.kinematics import PatientCart, instrument_geometry


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "demo",
        help="the end-to-end AR demonstration on the simulated dVRK twin",
        description="Calibrate, record the expert in setup A, replay the ghosts over setup B's live video and "
        "measure them against ground truth. Writes AR videos, the recording, the rig, stills and report.html.",
    )
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--task", default="wire-chaser", help="wire-chaser or pick-and-place")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed (0.25 to 2 typical)")
    parser.add_argument("--resolution", default=None, help="per eye, WxH (default 960x540; --quick 640x360)")
    parser.add_argument("--fps", type=float, default=None, help="video rate of the twin (default 15; --quick 5)")
    parser.add_argument("--play-seconds", type=float, default=None, help="play only this much of the recording")
    parser.add_argument("--quick", action="store_true", help="small and short (for tests): about a minute")
    add_errors_option(parser)
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--walkthrough", action="store_true", help="the tour of the foundations instead")
    parser.add_argument("--samples", type=int, default=1000, help="walkthrough: random joint vectors for the IK check")
    parser.add_argument("--no-render", action="store_true", help="walkthrough: skip the rendered endoscope view")
    parser.set_defaults(func=run_demo_command)


def run_demo_command(args: argparse.Namespace) -> int:
    import sys

    if args.walkthrough:
        return run(args)
    from dvstear.eval.end_to_end import DemoConfig, run_demo
    from dvstear.sim.endoscope import parse_resolution

    kw: dict = {"task": args.task, "seed": args.seed, "speed": args.speed, "errors": args.errors}
    if args.resolution:
        kw["resolution"] = parse_resolution(args.resolution)
    if args.fps:
        kw["fps"] = args.fps
    if args.play_seconds:
        kw["play_s"] = args.play_seconds
    cfg = DemoConfig.protocol(args.out, args.quick, **kw)
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print(m, flush=True))
    doc = run_demo(cfg, progress=say)
    if args.json:
        from dvstear.cli.common import print_json

        keys = (
            "tip_error_mm",
            "angle_error_deg",
            "image_error_px",
            "tip_error_mm_without_api_correction",
            "tip_error_mm_rigid_correction",
            "ecm_rotation_deg",
            "errors",
            "correction",
            "video_latency_compensated_ms",
        )
        print_json(
            {
                **{k: doc[k] for k in keys},
                "playback": doc["playback"],
                "timings_s": doc["timings_s"],
                "outputs": doc["outputs"],
            }
        )
        return 0
    print("\nGhost against the expert's true instrument in setup B (mean / p95):")
    for psm in sorted(doc["tip_error_mm"]):
        t, a, p = doc["tip_error_mm"][psm], doc["angle_error_deg"][psm], doc["image_error_px"][psm]
        r = doc["tip_error_mm_without_api_correction"][psm]
        g = doc["tip_error_mm_rigid_correction"][psm]
        print(
            f"  {psm}: tip {t['mean']:.2f} / {t['p95']:.2f} mm ({doc['correction']} correction), "
            f"orientation {a['mean']:.2f} / {a['p95']:.2f} deg, image {p['mean']:.1f} / {p['p95']:.1f} px; "
            f"the paper's rigid correction {g['mean']:.2f} / {g['p95']:.2f} mm; none {r['mean']:.1f} mm"
        )
    print(
        f"  (twin error profile {doc['errors']}, endoscope moved up to {doc['ecm_rotation_deg']:.0f} deg, "
        f"video latency compensated {doc['video_latency_compensated_ms']:.0f} ms; paper, real dVRK: 3.86 mm)"
        f"\nreport: {doc['outputs']['report']}"
    )
    print(f"videos: {', '.join(doc['outputs']['videos'].values())}")
    print(f"total {doc['timings_s']['total_s']:.0f} s")
    return 0


def _mm(x: float) -> str:
    return f"{x * 1e3:.3f} mm"


def run(args: argparse.Namespace) -> int:
    print("dvstear kinematics walk-through (Si patient cart, packaged dVRK configuration files)\n")
    cart = PatientCart.si_default()
    psm = cart.psm("PSM1")
    print(f"1. PSM: {psm.source}\n   instrument {psm.tool.key} ({psm.tool.description}) from {psm.tool.source}")
    q = np.zeros(6)
    home = psm.fk(q)
    q[2] = 0.10
    inserted = psm.fk(q)
    print(f"   tool frame at q=0:          ({', '.join(_mm(v) for v in home[:3, 3])})  [expected (0, 0, 6.5 mm)]")
    print(
        f"   tool frame at insertion 0.1: ({', '.join(_mm(v) for v in inserted[:3, 3])})  [expected (0, 0, -93.5 mm)]"
    )

    print("\n2. Setup joints at the file's simulated positions, composed as the console does:")
    q_ecm = np.array([0.0, 0.0, 0.12, 0.0])
    cart_T_ecm = cart.cart_T_ecm(q_ecm)
    print(f"   /ECM/measured_cp  (cart_T_ecm) origin: ({', '.join(_mm(v) for v in cart_T_ecm[:3, 3])})")
    q_psm = np.array([0.1, -0.1, 0.14, 0.3, 0.2, -0.1])
    graph = FrameGraph()
    graph.add("cart", "ecm", cart_T_ecm)
    for name in ("PSM1", "PSM3"):
        ecm_T_psm = cart.ecm_T_psm(name, q_psm, q_ecm)
        graph.add("ecm", name, ecm_T_psm)
        graph.add("cart", f"{name}_rcm", cart.cart_T_psmrcm(name))
        graph.add(f"{name}_rcm", name, cart.psm(name).fk(q_psm))
        dist = np.linalg.norm(ecm_T_psm[:3, 3])
        print(
            f"   /{name}/measured_cp (ecm_T_psm) origin: ({', '.join(_mm(v) for v in ecm_T_psm[:3, 3])}),"
            f" {_mm(float(dist))} from the endoscope tip"
        )
    problems = graph.check_consistency(tol_m=1e-9, tol_rad=1e-9)
    print(f"   frame graph over {len(graph.frames)} frames: {problems or 'consistent'}")
    d, a = transform_error(graph.get("PSM1", "PSM3"), invert(graph.get("PSM3", "PSM1")))
    print(f"   PSM1_T_PSM3 both ways agree to {d:.1e} m, {a:.1e} rad")

    print(f"\n3. PSM inverse kinematics over {args.samples} seeded random joint vectors inside the limits:")
    rng = np.random.default_rng(args.seed)
    worst_q = worst_p = worst_r = 0.0
    for _ in range(args.samples):
        qr = rng.uniform(psm.chain.lower, psm.chain.upper)
        target = psm.fk(qr)
        qs = psm.ik(target, q_ref=qr + rng.normal(0.0, 0.02, 6))
        dp, dr = transform_error(psm.fk(qs), target)
        worst_q = max(worst_q, float(np.max(np.abs(qs - qr))))
        worst_p, worst_r = max(worst_p, float(dp)), max(worst_r, float(dr))
    print(f"   max |IK(FK(q)) - q| = {worst_q:.1e};  max FK(IK(pose)) error = {worst_p:.1e} m, {worst_r:.1e} rad")

    print("\n4. Ghost-tool geometry (Large Needle Driver), parts placed backwards from the tool pose:")
    geo = instrument_geometry(psm)
    print(
        f"   pitch-to-yaw {_mm(geo.pitch_to_yaw_m)}, jaw length {_mm(geo.dimensions.jaw_length_m)},"
        f" shaft diameter {_mm(geo.dimensions.shaft_diameter_m)}"
    )
    parts = geo.part_poses(inserted, q_wrist_pitch=0.0, q_wrist_yaw=0.0, jaw=0.6)
    frames = psm.chain.frames(q)
    d_shaft, _ = transform_error(parts["shaft"], frames[3])
    d_body, _ = transform_error(parts["body"], frames[4])
    print(f"   shaft and body frames match the arm's own DH frames to {max(d_shaft, d_body):.1e} m")
    tip = parts["jaw_left"] @ np.array([*geo.jaw_tip_w, 1.0])
    print(f"   left jaw tip (jaw 0.6 rad) in the RCM frame: ({', '.join(_mm(v) for v in tip[:3])})")
    _twin_walkthrough(args)
    print("\nDone. Next: `dvstear kinematics fk --arm psm-si --joints 0,0,0.1,0,0,0`,")
    print("      `dvstear sim snapshot --task pick-and-place --setup B --out snap/`, `dvstear sim errors --setup C`.")
    return 0


def _twin_walkthrough(args: argparse.Namespace) -> None:
    import cv2

    from dvstear.sim import DVRKTwin
    from dvstear.sim.collision import SerialCollisionEmitter
    from dvstear.sim.stats import reported_pose_errors

    print("\n5. The simulated dVRK twin: three setups of the same cart (setup joints, endoscope, task moved):")
    for setup in ("A", "B", "C"):
        twin = DVRKTwin(task="wire-chaser", setup=setup, seed=args.seed)
        stats = [reported_pose_errors(twin, arm, step_s=1.0) for arm in twin.psm_names]
        text = "; ".join(
            f"{s.arm} {s.l2_mm_mean:.1f} mm (instrument part {s.instrument_mm_mean:.1f} mm)" for s in stats
        )
        print(f"   setup {setup}: reported-vs-true /PSMx/measured_cp error {text}")
    twin = DVRKTwin(task="wire-chaser", setup="A", seed=args.seed)
    print(
        f"   scripted expert: {twin.task.name}, {twin.run.duration_s:.1f} s, {len(twin.run.clutch)} clutch presses, "
        f"segments at {', '.join(f'{k} {v:.1f} s' for k, v in twin.run.segments.items())}"
    )
    if not args.no_render:
        from dvstear.sim.sources import SimVideoSource

        stamp = twin.epoch_ns + twin.duration_ns // 3
        video = SimVideoSource(twin)
        frame = video.frame_at(stamp)
        video.stop()
        args.out.mkdir(parents=True, exist_ok=True)
        for name, img in (("left.png", frame.left), ("right.png", frame.right)):
            cv2.imwrite(str(args.out / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        detector = cv2.aruco.ArucoDetector(twin.task.aruco_dictionary_object(), params)
        _, ids, _ = detector.detectMarkers(cv2.cvtColor(frame.left, cv2.COLOR_RGB2GRAY))
        found = sorted(int(i) for i in ids.ravel()) if ids is not None else []
        print(
            f"   rendered stereo view ({frame.left.shape[1]}x{frame.left.shape[0]} per eye) -> {args.out}/left.png, "
            f"right.png; ArUco markers found in the left image: {found}"
        )
    contact = {"now": False}
    with SerialCollisionEmitter(lambda: contact["now"]) as emitter:
        import serial

        with serial.Serial(emitter.port, 115200, timeout=0.5) as port:
            lines = [port.readline().decode().strip() for _ in range(3)]
    print(f"   collision circuit on {emitter.port}: {' | '.join(lines)}")
