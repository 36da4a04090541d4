"""``dvstear eval``: the accuracy of the method measured on the twin against its ground truth."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dvstear.calibration.correction_model import CORRECTION_MODELS
from dvstear.cli.common import UsageError, add_errors_option, add_executor_options, executor_config, print_json


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "eval",
        help="accuracy on the twin against ground truth (ghost errors with the endoscope moving)",
        description="Measure the method on the simulated dVRK against its ground truth. Every figure states the "
        "twin's error profile and whether the endoscope moved; none uses the twin's truth as a calibration.",
    )
    esub = parser.add_subparsers(
        dest="eval_command", required=True, metavar="{ghost,paper,montecarlo,extrapolation,sources,follow,tracking}"
    )
    sa = esub.add_parser(
        "sources",
        help="the error budget: the whole pipeline with each error source of the realistic profile alone (or removed)",
        description="Calibrates one robot, records its expert and replays it (quick protocol) once with the full "
        "realistic profile and once per error source with only that source on (--mode only) or only that source "
        "off (--mode without), the robot's draw kept; the ghost tip error of each correction per profile.",
    )
    sa.add_argument("--out", type=Path, default=Path("out/sources"))
    sa.add_argument("--seed", type=int, default=0, help="the robot and session seed")
    sa.add_argument("--setups", default="B", help="the novice's setups, comma-separated")
    sa.add_argument("--mode", choices=("only", "without"), default="only")
    sa.add_argument("--sources", help="comma-separated sources (default: all of dvstear.sim.errors.SOURCES)")
    add_executor_options(sa)
    sa.add_argument("--json", action="store_true")
    sa.set_defaults(func=run_sources_command)
    ex = esub.add_parser(
        "extrapolation",
        help="each correction fitted on touches in one half of a PSM's workspace, measured on the other half",
        description="Per robot and PSM, the arm's motion is cut in two along its principal axis; 16 touches are "
        "taken in one half, the rigid, the pose-dependent and the rig's (held where it was fitted) corrections are "
        "fitted on them and measured against the truth over the other half; both halves in turn. The endoscope "
        "is still; only the arm's kinematics enter.",
    )
    ex.add_argument("--robots", type=int, default=5, help="how many robots (seeds 0, 1, ...)")
    ex.add_argument("--setup", default="A")
    add_errors_option(ex)
    ex.add_argument("--json", action="store_true")
    ex.set_defaults(func=run_extrapolation_command)
    mc = esub.add_parser(
        "montecarlo",
        help="ghost errors of both corrections over seeds (robots, sessions) x setups, with the spread",
    )
    mc.add_argument("--out", type=Path, default=Path("out/montecarlo"))
    mc.add_argument(
        "--robots",
        type=int,
        default=20,
        help="how many robots, each with its own calibration, touches, recording and novice sessions (default 20)",
    )
    mc.add_argument("--seeds", type=int, dest="robots", help=argparse.SUPPRESS)  # the older name
    mc.add_argument(
        "--first-robot",
        type=int,
        default=None,
        help="the first robot seed (default 1000: seeds 0-9 chose the method's priors and thresholds; refused)",
    )
    mc.add_argument("--setups", default="B,C", help="the novice's setups, comma-separated")
    mc.add_argument(
        "--corrections",
        default="rig,rigid,pose",
        help="the corrections compared, comma-separated: rig (the rig's choice per PSM), rigid (the paper's), pose",
    )
    add_errors_option(mc)
    mc.add_argument("--full", action="store_true", help="the full demo protocol instead of the quick one")
    add_executor_options(mc)
    mc.add_argument("--json", action="store_true")
    mc.set_defaults(func=run_montecarlo_command)
    pp = esub.add_parser(
        "paper",
        help="every measurement of the paper (Tables I-V), the ghosts over setups B and C, an HTML report",
        description="Calibrates the twin with the paper's protocol (40 board views, 31 + 10 ECM motions, 8 + 8 "
        "touches), records the expert with the endoscope moving, and measures Tables I-V and the ghosts of both "
        "corrections beside the paper's figures. Writes DIR/paper.html, DIR/paper.json, DIR/rig, DIR/expert.",
    )
    pp.add_argument("--out", type=Path, default=Path("out/eval"), help="output folder")
    pp.add_argument("--setup", default="A", help="the expert's setup (default A)")
    pp.add_argument("--seed", type=int, default=0, help="the robot and session seed")
    add_errors_option(pp)
    pp.add_argument("--quick", action="store_true", help="a small protocol (10 views, 14 motions, 8 tracker poses)")
    pp.add_argument(
        "--correction",
        choices=("rigid",),
        default=None,
        help="rigid: the paper's method alone (its rigid correction and one-eye registration in the playback); "
        "default: both corrections, stereo registration",
    )
    add_executor_options(pp)
    pp.add_argument("--json", action="store_true")
    pp.set_defaults(func=run_paper_command)
    g = esub.add_parser(
        "ghost",
        help="replay a twin recording over another setup with the endoscope moving; ghost tip errors",
        description="Replays a recording made on the twin (with a rig, not --oracle) over a setup of the same "
        "robot: the task is registered with the rig, the endoscope is moved during the playback (two clutch-and-"
        "camera-pedal moves, tens of degrees) and the ghost's jaw tips are compared with the expert's true ones.",
    )
    g.add_argument(
        "--rig",
        type=Path,
        required=True,
        help="the robot's calibration in both sessions: the recording's poses are made again with it "
        "(its hand-eye and corrections) and the playback uses it",
    )
    g.add_argument("--recording", type=Path, required=True, help="a recording made on the twin (dvstear record/demo)")
    g.add_argument("--setup", default="B", help="the novice's setup (A, B, C; default B)")
    g.add_argument("--seed", type=int, default=1, help="the novice session's seed (the endoscope's moves)")
    add_errors_option(g)
    g.add_argument(
        "--correction",
        choices=(*CORRECTION_MODELS, "none"),
        help="the rig's correction to make the recording's poses with: rigid (the paper's), pose-dependent, "
        "or none (default: the rig's choice, the one recordings use)",
    )
    g.add_argument(
        "--as-recorded",
        action="store_true",
        help="replay the task-frame poses the recording stored (made with the rig of its day) instead of "
        "making them again with --rig; only the playback then uses --rig (with --correction none: the "
        "recording's own constants without their correction)",
    )
    g.add_argument(
        "--ghost",
        choices=("expert", "rcm"),
        default="expert",
        help="expert: the recorded instrument (the paper's); rcm: the expert's tool pose held by the novice's arm",
    )
    g.add_argument(
        "--session-api",
        choices=("auto", "yes", "no"),
        default="auto",
        help="the novice's session makes its own API correction first (the live arms' kinematics need it); "
        "auto: for --ghost rcm only",
    )
    g.add_argument("--fps", type=float, default=10.0, help="played frames per second")
    g.add_argument("--speed", type=float, default=1.0, help="playback speed")
    g.add_argument("--play-seconds", type=float, help="play only this much (default: all; --quick 12 s)")
    g.add_argument("--still", action="store_true", help="keep the endoscope still (for comparison)")
    g.add_argument("--no-temporal", action="store_true", help="ignore the rig's video latency (for comparison)")
    g.add_argument("--ablation", action="store_true", help="every correction turned off in turn (a table, or --json)")
    g.add_argument("--quick", action="store_true", help="640x360 registration, 12 s of playback")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=run_ghost)

    f = esub.add_parser(
        "follow",
        help="live follow scoring against a twin novice whose lag and offset are known",
        description="The twin's follower performs the recording's expert run LAG seconds behind the ghosts and "
        "OFFSET off, on another setup with the endoscope moving; the live scorer's lag and distance are compared "
        "with what it was made to do.",
    )
    f.add_argument("--rig", type=Path, required=True, help="the rig the recording was made with")
    f.add_argument("--recording", type=Path, required=True, help="a recording made on the twin")
    f.add_argument("--setup", default="B", help="the novice's setup (A, B, C; default B)")
    f.add_argument("--lag", type=float, default=0.8, help="how far behind the ghosts the follower is (s)")
    f.add_argument("--offset-mm", default="3,0,0", help="the follower's offset in the task frame, x,y,z mm")
    f.add_argument("--seconds", type=float, default=20.0, help="seconds of following")
    f.add_argument("--still", action="store_true", help="keep the endoscope still")
    f.add_argument(
        "--no-session-api",
        action="store_true",
        help="score with the rig's API correction instead of one made in the follower's session (for comparison)",
    )
    add_errors_option(f)
    f.add_argument("--json", action="store_true")
    f.set_defaults(func=run_follow)

    t = esub.add_parser(
        "tracking",
        help="the --ecm-tracking modes (kinematic, visual, fused) on the same frames, markers partly hidden",
        description="Replays a twin recording over another setup with the endoscope moving, renders the frames with "
        "a share of the markers hidden by shaft-like bars, and scores the ghosts of each tracking mode against the "
        "expert's true instruments: tip error and jitter.",
    )
    t.add_argument("--rig", type=Path, required=True, help="the rig the recording was made with")
    t.add_argument("--recording", type=Path, required=True, help="a recording made on the twin")
    t.add_argument("--setup", default="B", help="the novice's setup (A, B, C; default B)")
    t.add_argument("--seed", type=int, default=1, help="the novice session's seed (the endoscope's moves)")
    t.add_argument("--occlusion", type=float, default=0.4, help="share of the markers hidden at any time (0..1)")
    t.add_argument("--seconds", type=float, default=20.0, help="seconds of playback")
    t.add_argument("--fps", type=float, default=10.0, help="frames per second")
    add_errors_option(t)
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=run_tracking)


def run_tracking(args: argparse.Namespace) -> int:
    from dvstear.calibration.rig import Rig
    from dvstear.eval.tracking_eval import TrackingEvalConfig, eval_tracking

    if not 0.0 <= args.occlusion <= 1.0:
        raise UsageError("--occlusion is a share between 0 and 1")
    if not args.rig.is_dir():
        raise UsageError(f"--rig {args.rig}: no such rig folder")
    cfg = TrackingEvalConfig(
        setup=args.setup,
        seed=args.seed,
        errors=args.errors,
        seconds=args.seconds,
        fps=args.fps,
        occlusion=args.occlusion,
    )
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print(m, flush=True))
    doc = eval_tracking(Rig(args.rig), args.recording, cfg, progress=say)
    if args.json:
        print_json(doc)
        return 0
    print(
        f"setup {doc['setup']}, {doc['errors']} errors, endoscope moved up to {doc['ecm_rotation_deg']:.0f} deg, "
        f"{100 * doc['occlusion']:.0f} % of the markers hidden, {doc['frames']} frames:"
    )
    for mode, m in doc["modes"].items():
        cells = "; ".join(
            f"{p} tip {v['mean']:.2f} mm (p95 {v['p95']:.2f}), jitter {m['jitter_px'][p]:.2f} px"
            for p, v in sorted(m["tip_error_mm"].items())
        )
        tr = m["tracking"]
        print(f"  {mode:9s} {cells}; markers read in {100 * tr['measured_fraction']:.0f} % of frames")
    return 0


def run_follow(args: argparse.Namespace) -> int:
    from dvstear.calibration.rig import Rig
    from dvstear.eval.follow_eval import FollowEvalConfig, eval_follow

    try:
        off = tuple(float(v) for v in args.offset_mm.split(","))
    except ValueError:
        off = ()
    if len(off) != 3:
        raise UsageError(f"--offset-mm expects x,y,z in mm, got {args.offset_mm!r}")
    if not 0.0 <= args.lag <= 3.0:
        raise UsageError("--lag must be between 0 and 3 s (the scorer looks up to 3 s back)")
    if not args.rig.is_dir():
        raise UsageError(f"--rig {args.rig}: no such rig folder")
    cfg = FollowEvalConfig(
        setup=args.setup,
        lag_s=args.lag,
        offset_mm=off,
        errors=args.errors,
        seconds=args.seconds,
        ecm_moves=not args.still,
        novice_api=not args.no_session_api,
    )
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print(m, flush=True))
    doc = eval_follow(Rig(args.rig), args.recording, cfg, progress=say)
    if args.json:
        print_json(doc)
        return 0
    print(
        f"follower {doc['true_lag_s']:g} s behind, {doc['true_offset_mm']:.1f} mm off (setup {doc['setup']}, "
        f"{doc['errors']} errors):"
    )
    for psm, v in doc["follow"].items():
        print(
            f"  {psm}: scored lag "
            + ("- (the ghost stood still)" if v["lag_s"] is None else f"{v['lag_s']:.2f} s")
            + f", distance {v['error_mm']['mean']:.2f} mm mean "
            f"(truth {doc['true_error_mm'][psm]:.2f} mm; {v['error_at_zero_lag_mm']:.1f} mm without the lag)"
        )
    return 0


def run_ghost(args: argparse.Namespace) -> int:
    from dvstear.calibration.rig import Rig
    from dvstear.eval.ghost_eval import GhostEvalConfig, eval_ghost

    if not args.fps > 0 or not args.speed > 0:
        raise UsageError("--fps and --speed must be positive")
    if not args.rig.is_dir():
        raise UsageError(f"--rig {args.rig}: no such rig folder")
    cfg = GhostEvalConfig(
        setup=args.setup,
        seed=args.seed,
        errors=args.errors,
        correction=args.correction,
        fps=args.fps,
        speed=args.speed,
        quick=args.quick,
        ecm_moves=not args.still,
        play_s=args.play_seconds,
        temporal=not args.no_temporal,
        ghost=args.ghost,
        novice_api=None if args.session_api == "auto" else args.session_api == "yes",
        as_recorded=args.as_recorded,
    )
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print(m, flush=True))
    if args.ablation:
        from dvstear.eval.ghost_eval import ablation

        table = ablation(Rig(args.rig), args.recording, cfg, progress=say)
        if args.json:
            print_json({"errors": args.errors, "setup": args.setup, "ablation": table})
            return 0
        print(f"ghost tip error (mm, mean / p95), setup {args.setup}, error profile {args.errors}:")
        for name, d in table.items():
            cells = ", ".join(f"{p} {v['mean']:.2f} / {v['p95']:.2f}" for p, v in sorted(d["tip_error_mm"].items()))
            print(f"  {name:48s} {cells}  (endoscope up to {d['ecm_rotation_deg']:.0f} deg)")
        return 0
    doc = eval_ghost(Rig(args.rig), args.recording, cfg, progress=say)
    if args.json:
        print_json(doc)
        return 0
    print(
        f"ghost against the expert's true instruments, setup {doc['setup']}, error profile {doc['errors']}, "
        f"{doc['correction']} correction, endoscope moved up to {doc['ecm_rotation_deg']:.0f} deg, "
        f"{doc['frames']} frames:"
    )
    for psm in sorted(doc["tip_error_mm"]):
        t, a, p = doc["tip_error_mm"][psm], doc["angle_error_deg"][psm], doc["image_error_px"][psm]
        print(
            f"  {psm}: tip {t['mean']:.2f} mm mean, {t['p95']:.2f} p95; orientation {a['mean']:.2f} deg; "
            f"image {p['mean']:.1f} px mean; shaft {doc['shaft_rcm_distance_mm'][psm]['mean']:.1f} mm from "
            f"the arm's RCM"
        )
    for psm, r in doc.get("rcm_reach", {}).items():
        print(
            f"  {psm} rcm ghost: out of reach by {r['angle_deg']['mean']:.1f} deg mean, "
            f"{r['angle_deg']['max']:.1f} max; warning colour {100 * r['warned_fraction']:.0f} % of frames"
        )
    return 0


def run_paper_command(args: argparse.Namespace) -> int:
    from dvstear.eval.paper import PaperConfig, run_paper

    say = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print(m, flush=True))
    cfg = PaperConfig(args.out, args.setup, args.seed, args.errors, args.quick, correction=args.correction)
    doc = run_paper(cfg, progress=say, executor=executor_config(args))
    if args.json:
        print_json({k: v for k, v in doc.items() if k != "calibration_tables"})
        return 0
    t1 = doc["table_i"]
    print(
        f"\nTable I (L2 mm, mean; against the held marker's PnP, as the paper): paper PSM1 3.06, PSM3 4.66; "
        f"twin ({doc['errors']} errors, endoscope moving):"
    )
    for model in CORRECTION_MODELS:
        print(f"  {model:5s} PSM1 {t1[model]['PSM1']['l2']['mean']:.2f}, PSM3 {t1[model]['PSM3']['l2']['mean']:.2f}")
    print(
        f"  (the recorded tool against where it really was, rigid: PSM1 {t1['rigid']['PSM1']['truth_l2']['mean']:.2f}, "
        f"PSM3 {t1['rigid']['PSM3']['truth_l2']['mean']:.2f})"
    )
    print(doc["calibration_tables"])
    for eye in ("left", "right"):
        t5 = doc["table_v"][eye]
        print(
            f"Table V {eye}: L2 {t5['l2']['mean']:.2f} mm, {t5['angle']['mean']:.2f} deg over "
            f"{t5['compared']} of {doc['table_v']['n'] - 1} motions; the registration alone "
            f"{t5['registration_alone']['l2']['mean']:.2f} mm, {t5['registration_alone']['angle']['mean']:.2f} deg"
        )
    for key, g in doc["ghosts"].items():
        print(
            f"ghosts {key}: PSM1 {g['tip_error_mm']['PSM1']['mean']:.2f} mm, "
            f"PSM3 {g['tip_error_mm']['PSM3']['mean']:.2f} mm "
            f"(endoscope up to {g['ecm_rotation_deg']:.0f} deg)"
        )
    print(f"beside the paper ({doc['method']}; twin / paper, ratio):")
    for key in ("table_I", "table_III", "table_IV", "table_IV_in_sample", "table_V", "ghost_tip_error"):
        v = doc.get(key)
        items = [("", v)] if v is None or "twin" in v else list(v.items())
        for sub, b in items:
            if b is not None:
                print(f"  {key} {sub}: {b['twin']:.2f} / {b['paper']:.2f} mm ({b['ratio']:.2f}x)")
    print(f"report: {doc['report']}")
    return 0


def run_extrapolation_command(args: argparse.Namespace) -> int:
    from dvstear.eval.extrapolation import extrapolation_summary

    if args.robots < 1:
        raise UsageError("--robots must be at least 1")
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print(m, flush=True))
    doc = extrapolation_summary(list(range(args.robots)), setup=args.setup, errors=args.errors, progress=say)
    if args.json:
        print_json(doc)
        return 0
    print(f"errors {doc['errors']}, setup {doc['setup']}, endoscope {doc['endoscope']}; on the half not touched:")
    for psm, s in doc["per_psm"].items():
        print(
            f"{psm}: rigid {s['rigid_mm']:.2f} mm, pose {s['pose_mm']:.2f} mm (worse than rigid in "
            f"{s['pose_worse_than_rigid']} of {s['runs']}), rig {s['rig_mm']:.2f} mm (worse in "
            f"{s['rig_worse_than_rigid']} of {s['runs']})"
        )
    return 0


def run_montecarlo_command(args: argparse.Namespace) -> int:
    from dvstear.eval.montecarlo import (
        EVALUATION_SEED_BASE,
        MC_MODELS,
        WORKING_ARM,
        evaluation_seeds,
        run_montecarlo,
    )

    if args.robots < 1:
        raise UsageError("--robots must be at least 1")
    try:
        seeds = evaluation_seeds(args.robots, EVALUATION_SEED_BASE if args.first_robot is None else args.first_robot)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print(m, flush=True))
    setups = tuple(s.strip() for s in args.setups.split(",") if s.strip())
    models = tuple(s.strip() for s in args.corrections.split(",") if s.strip())
    unknown = [m for m in models if m not in MC_MODELS]
    if unknown or not models:
        raise UsageError(f"--corrections: {', '.join(unknown) or 'none given'} (known: {', '.join(MC_MODELS)})")
    doc = run_montecarlo(
        args.out,
        seeds,
        setups,
        args.errors,
        not args.full,
        progress=say,
        models=models,
        executor=executor_config(args),
    )
    if args.json:
        print_json(doc)
        return 0
    print(
        f"{len(seeds)} robots (seeds {seeds[0]}-{seeds[-1]}; tuning seeds {doc['tuning_seeds'][0]}-"
        f"{doc['tuning_seeds'][-1]} kept out), errors {doc['errors']}, setups {', '.join(setups)}, endoscope moving"
    )
    for model, h in doc["headline"].items():
        if h:
            print(
                f"{WORKING_ARM} (the working arm), {model:5s}: mean tip error {h['mean']:.2f} +- {h['std']:.2f} mm "
                f"over robots (median {h['median']:.2f}, {h['min']:.2f} to {h['max']:.2f})"
            )
    for model, s in doc["summary"].items():
        ratio = s.get("ratio_to_rigid")
        extra = (
            f"; {ratio['mean']:.2f} of the rigid error on average, "
            f"below half in {ratio['runs_below_half']} of {s['runs']}"
            if ratio
            else ""
        )
        print(
            f"{model:5s}: mean tip error {s['mean_of_means']:.2f} +- {s['std_of_means']:.2f} mm over {s['runs']} runs "
            f"({s['min_mean']:.2f} to {s['max_mean']:.2f}); p95 {s['mean_p95']:.2f} mm on average, worst "
            f"{s['max_p95']:.2f} mm{extra}"
        )
    return 0


def run_sources_command(args: argparse.Namespace) -> int:
    from dvstear.eval.montecarlo import run_source_ablation
    from dvstear.sim.errors import SOURCES

    sources = None
    if args.sources:
        sources = tuple(s.strip() for s in args.sources.split(",") if s.strip())
        unknown = [s for s in sources if s not in SOURCES]
        if unknown:
            raise UsageError(f"unknown error source(s) {', '.join(unknown)} (known: {', '.join(SOURCES)})")
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print(m, flush=True))
    setups = tuple(s.strip() for s in args.setups.split(",") if s.strip())
    doc = run_source_ablation(
        args.out, args.seed, setups, args.mode, sources, progress=say, executor=executor_config(args)
    )
    if args.json:
        print_json(doc)
        return 0
    models = list(next(iter(doc["profiles"].values())))
    print(f"ghost tip error, mean (p95) mm, seed {args.seed}, setups {', '.join(setups)}, endoscope moving")
    print(f"{'profile':28s}" + "".join(f"{m:>16s}" for m in models))
    for profile, summ in doc["profiles"].items():
        cells = "".join(f"{summ[m]['mean_of_means']:8.2f} ({summ[m]['mean_p95']:5.2f})" for m in models)
        print(f"{profile:28s}{cells}")
    return 0
