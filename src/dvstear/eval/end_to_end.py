"""The whole method on the twin, end to end: what ``dvstear demo`` runs.

1. calibrate the stereo endoscope, hand-eye and API correction from rendered images and reported
   kinematics (setup A) into a rig folder;
2. register the task and record the scripted expert in setup A (eq. 1, MCAP, collision circuit);
3. switch to setup B: other setup joints, endoscope pose and task placement; register again;
4. play the demonstration over setup B's live stereo video while the twin's novice follows it,
   writing the AR videos (left, right, side by side) and stills;
5. measure against ground truth where the ghost sits compared to where the expert was (task
   frame mm / deg, image px per eye), with and without API correction, and write a report.

The pipeline sees only images and reported kinematics; the twins' truth is used only in step 5.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dvstear.backends import SourceConfig, open_sources
from dvstear.calibration.rig import Rig
from dvstear.calibration.session import session_calibration
from dvstear.eval.ghost_accuracy import GhostErrors, ghost_errors, summary
from dvstear.eval.ghost_eval import GhostEvalConfig, camera_moves, novice_twin
from dvstear.eval.twin_calibration import TwinCalibrationReport, calibrate_twin, report_dict
from dvstear.geometry.transforms import rotation_angle_between
from dvstear.playback.clock import PlaybackClock
from dvstear.playback.compositor import Compositor
from dvstear.playback.outputs import StereoMp4Output
from dvstear.playback.player import Player
from dvstear.playback.trajectory import GhostTrajectory, calibration_from_rig
from dvstear.recording.reader import read_recording
from dvstear.recording.session import RecordingSession, SessionEvent
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.errors import ErrorModel
from dvstear.sim.twin import DVRKTwin

__all__ = ["DemoConfig", "run_demo"]


@dataclass(frozen=True)
class DemoConfig:
    out: Path
    task: str = "wire-chaser"
    seed: int = 0
    speed: float = 1.0
    resolution: tuple[int, int] = (960, 540)
    fps: float = 15.0
    play_s: float | None = None  # None: the whole recording
    board_views: int = 14
    n_fit: int = 16
    n_test: int = 6
    frames_per_pose: int = 2
    stills: int = 4
    errors: str = "realistic"

    @staticmethod
    def protocol(out: Path, quick: bool, **kw: Any) -> DemoConfig:
        """The quick protocol (``quick``) or the demo's, in ``out``."""
        return DemoConfig.quick(out, **kw) if quick else DemoConfig(out=out, **kw)

    def calibrate(self, rig: Rig, progress: Callable[[str], None] | None = None) -> TwinCalibrationReport:
        """The twin calibrated with this protocol (setup A, this seed and error profile) into ``rig``."""
        return calibrate_twin(
            setup="A",
            seed=self.seed,
            resolution=self.resolution,
            board_views=self.board_views,
            n_fit=self.n_fit,
            n_test=self.n_test,
            frames_per_pose=self.frames_per_pose,
            rig=rig,
            progress=progress,
            error_model=ErrorModel.profile(self.errors),
        )

    @staticmethod
    def quick(out: Path, **kw: Any) -> DemoConfig:
        base: dict[str, Any] = {
            "resolution": (640, 360),
            "fps": 5.0,
            "play_s": 4.0,
            "board_views": 10,
            "n_fit": 10,
            "n_test": 4,
            "frames_per_pose": 1,
            "stills": 2,
        }
        base.update(kw)
        return DemoConfig(out=out, **base)


def _record(cfg: DemoConfig, rig: Rig, bag: Path, say: Callable[[str], None]) -> tuple[DVRKTwin, dict[str, Any]]:
    endoscope = EndoscopeConfig(width=cfg.resolution[0], height=cfg.resolution[1])
    base = DVRKTwin(
        task=cfg.task, setup="A", seed=cfg.seed, endoscope=endoscope, error_model=ErrorModel.profile(cfg.errors)
    )
    # the surgeon moves the endoscope before the registration (so neither it nor the recording is at
    # the touches' ECM pose) and twice while demonstrating
    moves = camera_moves(base.run.duration_s, np.random.default_rng([cfg.seed, 31]))
    twin = dataclasses.replace(base, ecm_moves=moves)
    last = [0.0]

    def on_event(e: SessionEvent) -> None:
        if e.kind == "progress" and e.data["elapsed_s"] - last[0] >= 10.0:
            last[0] = e.data["elapsed_s"]
            say(f"  recorded {e.data['elapsed_s']:4.0f} s of {twin.duration_ns * 1e-9:.0f} s")

    with open_sources("sim", SourceConfig(twin=twin)) as src:
        cal, T_right = session_calibration(rig, src.robot, src.require_video(), twin.task, src.psms, src.tools)
        start = src.robot.clock.now_ns()
        session = RecordingSession(
            src,
            cal,
            bag,
            duration_s=(twin.end_ns - start) * 1e-9,
            c_T_ck_right=T_right,
            # the expert taps the camera pedal at the start, half way and at the end: the segments
            segments_by="camera",
            # (no collision circuit here: simulated time runs faster than the serial line; `dvstear record` has it)
            collision=False,
            on_event=on_event,
        )
        summary = session.run()
    stats = {"samples": summary.samples, "gaps": len(summary.gaps)}
    return twin, stats


def _plots(errors: dict[str, GhostErrors], out: Path) -> dict[str, str]:
    """PNG figures; returns name -> file name."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = {}
    corrected, raw, rigid = errors["with_api_correction"], errors["without_api_correction"], errors["rigid_correction"]
    psms = sorted(corrected.tip_mm)
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    log_bins = np.logspace(-2, 2, 81)  # 0.01 to 100 mm: with and without correction on one axis
    for k, psm in enumerate(psms):
        a, b = corrected.arrays(psm), raw.arrays(psm)
        color = f"C{k}"
        axes[0].hist(a["tip_mm"], bins=log_bins, alpha=0.6, color=color, label=f"{psm}")
        axes[0].hist(b["tip_mm"], bins=log_bins, histtype="step", color=color, label=f"{psm}, no API correction")
        r = rigid.arrays(psm)
        axes[0].hist(r["tip_mm"], bins=log_bins, histtype="step", ls="--", color=color, label=f"{psm}, rigid (paper)")
        axes[1].hist(a["angle_deg"], bins=30, alpha=0.6, color=color, label=f"{psm}")
        axes[2].hist(np.concatenate([a["px_left"], a["px_right"]]), bins=30, alpha=0.6, color=color, label=f"{psm}")
    axes[0].axvline(3.86, ls="--", color="k", lw=0.8, label="paper (real dVRK), mean")
    axes[0].set_xscale("log")
    axes[0].set_xlabel("tip error in the task frame (mm)")
    axes[1].set_xlabel("orientation error (deg)")
    axes[2].set_xlabel("image error, both eyes (px)")
    for ax in axes:
        ax.set_ylabel("frames")
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "error_distributions.png", dpi=110)
    plt.close(fig)
    files["error_distributions"] = "error_distributions.png"

    fig, axes = plt.subplots(len(psms), 2, figsize=(13, 4 * len(psms)), squeeze=False)
    for row, psm in enumerate(psms):
        a, b = corrected.arrays(psm), raw.arrays(psm)
        ax = axes[row][0]
        ax.plot(a["true_tip_s"][:, 0] * 1e3, a["true_tip_s"][:, 1] * 1e3, "k-", lw=2, label="expert (truth)")
        ax.plot(a["ghost_tip_s"][:, 0] * 1e3, a["ghost_tip_s"][:, 1] * 1e3, "-", lw=1, label="ghost")
        ax.plot(b["ghost_tip_s"][:, 0] * 1e3, b["ghost_tip_s"][:, 1] * 1e3, ":", lw=1, label="ghost, no API correction")
        ax.set_aspect("equal")
        ax.set_xlabel("task x (mm)")
        ax.set_ylabel("task y (mm)")
        ax.set_title(f"{psm} jaw tip, top view of the task")
        ax.legend(fontsize=8)
        ax = axes[row][1]
        ax.plot(a["rec_s"], a["tip_mm"], label="the rig's correction")
        ax.plot(rigid.arrays(psm)["rec_s"], rigid.arrays(psm)["tip_mm"], "--", label="rigid (paper)")
        ax.plot(b["rec_s"], b["tip_mm"], label="without")
        ax.set_yscale("log")
        ax.set_xlabel("recording time (s)")
        ax.set_ylabel("tip error (mm)")
        ax.set_title(f"{psm} tip error along the demonstration")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "trajectories.png", dpi=110)
    plt.close(fig)
    files["trajectories"] = "trajectories.png"
    return files


def _html(out: Path, summary_doc: dict[str, Any], figures: dict[str, str], stills: list[str]) -> Path:
    def table(key: str, unit: str) -> str:
        rows = []
        for label, doc in (
            (f"{summary_doc['correction']} correction (the rig's)", summary_doc),
            ("rigid correction (the paper's)", summary_doc["rigid_correction"]),
            ("without API correction", summary_doc["without_api_correction"]),
        ):
            for psm, s in doc[key].items():
                rows.append(
                    f"<tr><td>{psm}</td><td>{label}</td><td>{s['mean']:.3f}</td><td>{s['p95']:.3f}</td>"
                    f"<td>{s['max']:.3f}</td><td>{s['n']}</td></tr>"
                )
        return (
            f"<table><tr><th>PSM</th><th></th><th>mean ({unit})</th><th>p95</th><th>max</th><th>frames</th></tr>"
            + "".join(rows)
            + "</table>"
        )

    cal = summary_doc.get("calibration", {})
    html = f"""<!doctype html><html><head><meta charset="utf-8"><title>dvstear demo report</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto}}table{{border-collapse:collapse;margin:1em 0}}
td,th{{border:1px solid #bbb;padding:3px 8px;text-align:right}}img{{max-width:100%}}</style></head><body>
<h1>dvstear on the simulated dVRK: ghost accuracy</h1>
<p>Task <b>{summary_doc["task"]}</b>. The expert was recorded in setup A and replayed in setup B (setup joints,
endoscope pose and task placement changed) at {summary_doc["playback"]["speed"]}x over
{summary_doc["playback"]["frames"]} stereo frames ({summary_doc["resolution"][0]}x{summary_doc["resolution"][1]}).
Errors compare where the ghost is drawn with where the expert's instrument really was (the twin's ground truth).
For reference, the paper reports a mean ghost-to-instrument error of 3.86 mm on a real dVRK.</p>
<p><b>Twin error profile: {summary_doc["errors"]}</b>
(<code>dvstear sim errors --errors {summary_doc["errors"]}</code>).
The endoscope moved: {summary_doc["expert_ecm_moves"]} times around the expert's recording (before its registration and
during it) and during the playback, up to {summary_doc["ecm_rotation_deg"]:.0f} deg from the playback's registration
pose. Every calibration was estimated from rendered images and reported kinematics (none is the twin's truth); the
video's latency, estimated by the temporal calibration, was compensated by
{summary_doc["video_latency_compensated_ms"]:.1f} ms.</p>
<h2>Tip position in the task frame</h2>{table("tip_error_mm", "mm")}
<h2>Orientation</h2>{table("angle_error_deg", "deg")}
<h2>In the image (both eyes)</h2>{table("image_error_px", "px")}
<img src="{figures["error_distributions"]}"><img src="{figures["trajectories"]}">
<h2>Calibration (setup A)</h2><pre>{cal.get("tables", "")}</pre>
<h2>Stills (left | right)</h2>{"".join(f'<p><img src="{s}"></p>' for s in stills)}
<p>Files: <code>ar/left.mp4</code>, <code>ar/right.mp4</code>, <code>ar/side_by_side.mp4</code>,
<code>expert/</code> (MCAP recording), <code>rig/</code>, <code>summary.json</code>.</p>
</body></html>"""
    path = out / "report.html"
    path.write_text(html, encoding="utf-8")
    return path


def run_demo(cfg: DemoConfig, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    import cv2

    say = progress or (lambda _m: None)
    out = cfg.out
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    timings: dict[str, float] = {}

    # 1. calibration
    say(
        "[1/5] calibrating cameras, hand-eye and API correction on the twin "
        f"(setup A, {cfg.resolution[0]}x{cfg.resolution[1]})"
    )
    t0 = time.monotonic()
    rig = Rig(out / "rig")
    report = cfg.calibrate(rig, progress=lambda m: say("  " + m.strip()))
    timings["calibration_s"] = time.monotonic() - t0
    for line in report.tables().splitlines():
        say("  " + line)

    # 2. record the expert in setup A
    say("[2/5] registering the task and recording the scripted expert in setup A")
    t0 = time.monotonic()
    bag = out / "expert"
    if bag.exists():
        import shutil

        shutil.rmtree(bag)
    expert, rec_stats = _record(cfg, rig, bag, say)
    timings["recording_s"] = time.monotonic() - t0
    say(f"  wrote {bag}: {rec_stats['samples']} samples, {rec_stats['gaps']} gaps")
    rec = read_recording(bag)

    # 3. setup B: register again
    say("[3/5] setup B (setup joints, endoscope and task placement changed): registering the task")
    t0 = time.monotonic()
    traj = GhostTrajectory.from_recording(rec)
    duration_ns = traj.duration_ns if cfg.play_s is None else min(traj.duration_ns, int(cfg.play_s * 1e9 * cfg.speed))
    wall_s = duration_ns * 1e-9 / cfg.speed
    novice = novice_twin(
        expert, GhostEvalConfig(setup="B", seed=cfg.seed + 1, errors=cfg.errors, fps=cfg.fps), wall_s, cfg.resolution
    )
    live = open_sources("sim", SourceConfig(twin=novice, video_fps=cfg.fps))
    live.start()
    robot, video = live.robot, live.require_video()
    cal_b, _ = session_calibration(rig, robot, video, novice.task, novice.psm_names, live.tools)
    reg_ns = robot.clock.now_ns()
    timings["registration_b_s"] = time.monotonic() - t0

    # 4. play over setup B's live video
    traj_raw = GhostTrajectory.from_recording(rec, api_correction=False)
    traj_rigid = GhostTrajectory.from_recording(rec, calibration=calibration_from_rig(rec, rig, "rigid"))
    cams = (rig.camera("left"), rig.camera("right"))
    pclock = PlaybackClock(traj.start_ns, traj.start_ns + duration_ns, speed=cfg.speed, segments=tuple(traj.segments))
    n_frames = int(np.ceil(duration_ns / cfg.speed * 1e-9 * cfg.fps))
    say(
        f"[4/5] playing the expert over setup B's live stereo video: {n_frames} frames at {cfg.fps:g} fps, "
        f"{cfg.speed:g}x"
    )
    t0 = time.monotonic()
    comp = Compositor(traj, cal_b, cams, samples=4)
    videos = StereoMp4Output(out / "ar", cfg.resolution[0], cfg.resolution[1], cfg.fps)
    played: list[tuple[int, int, np.ndarray]] = []
    still_at = set(np.linspace(0, max(n_frames - 1, 0), cfg.stills).round().astype(int).tolist())
    stills: list[str] = []
    (out / "stills").mkdir(exist_ok=True)
    raw_at: dict[int, np.ndarray] = {}

    def on_raw(frame, k):  # type: ignore[no-untyped-def]
        if k in still_at:  # the camera's images as they came, before the ghosts are drawn on them
            raw_at[k] = np.hstack([frame.left, frame.right])

    def on_frame(frame, rec_ns, images):  # type: ignore[no-untyped-def]
        cart_T_ecm = player.ecm.at(frame.stamp_ns - player.video_latency_ns)  # what eq. 3 used
        if cart_T_ecm is not None:
            played.append((frame.stamp_ns, rec_ns, cart_T_ecm))
        k = player.stats.frames - 1
        if k in still_at:
            name = f"stills/frame_{k:04d}.png"
            pair = np.hstack([images[0], images[1]])
            cv2.imwrite(str(out / name), cv2.cvtColor(pair, cv2.COLOR_RGB2BGR))
            raw = raw_at.pop(k)
            cv2.imwrite(str(out / f"stills/frame_{k:04d}_raw.png"), cv2.cvtColor(raw, cv2.COLOR_RGB2BGR))
            stills.append(name)

    latency_ns = rig.video_latency_ns() if rig.has_video_latency() else 0
    player = Player(video, robot, comp, pclock, [videos], on_frame=on_frame, video_latency_ns=latency_ns, on_raw=on_raw)
    last = [time.monotonic()]

    def tick(i: int, n: int) -> None:
        if time.monotonic() - last[0] > 10.0 or i == n:
            last[0] = time.monotonic()
            say(f"  frame {i}/{n}")

    try:
        stats = player.run(max_frames=n_frames, progress=tick)
    finally:
        player.close()
        comp.release()
        live.stop()
    timings["playback_s"] = time.monotonic() - t0

    # 5. accuracy against truth
    say("[5/5] measuring the ghosts against the expert's true instruments")
    expert_truth, novice_truth = expert.evaluation(), novice.evaluation()
    errs = {
        "with_api_correction": ghost_errors(traj, cal_b, cams, expert_truth, novice_truth, played),
        "without_api_correction": ghost_errors(traj_raw, cal_b, cams, expert_truth, novice_truth, played),
        "rigid_correction": ghost_errors(traj_rigid, cal_b, cams, expert_truth, novice_truth, played),
    }
    doc: dict[str, Any] = summary(errs["with_api_correction"])
    raw_doc = summary(errs["without_api_correction"])
    rigid_doc = summary(errs["rigid_correction"])
    doc["tip_error_mm_without_api_correction"] = raw_doc["tip_error_mm"]
    doc["without_api_correction"] = raw_doc
    doc["tip_error_mm_rigid_correction"] = rigid_doc["tip_error_mm"]
    doc["rigid_correction"] = rigid_doc
    reg_true = novice_truth.cart_T_ecm(novice_truth.capture_ns(reg_ns))
    doc["ecm_rotation_deg"] = max(
        (
            float(
                np.degrees(
                    rotation_angle_between(
                        reg_true[:3, :3], novice_truth.cart_T_ecm(novice_truth.capture_ns(v))[:3, :3]
                    )
                )
            )
            for v, _, _ in played
        ),
        default=0.0,
    )
    doc["errors"] = cfg.errors
    doc["correction"] = str(rec.metadata.get("correction_model", "rigid"))
    doc["video_latency_compensated_ms"] = latency_ns * 1e-6
    doc["expert_ecm_moves"] = len(expert.ecm_moves)
    doc.update(
        {
            "task": cfg.task,
            "resolution": list(cfg.resolution),
            "playback": {"speed": cfg.speed, "fps": cfg.fps, **stats.summary()},
            "recording": rec_stats,
            "calibration": {"tables": report.tables(), **report_dict(report)},
            "timings_s": {**timings, "total_s": time.monotonic() - t_start},
            "outputs": {
                "videos": {k: str(v) for k, v in videos.paths.items()},
                "recording": str(bag),
                "rig": str(rig.path),
                "stills": [str(out / s) for s in stills],
            },
        }
    )
    figures = _plots(errs, out)
    doc["outputs"]["report"] = str(_html(out, doc, figures, stills))
    (out / "summary.json").write_text(json.dumps(doc, indent=2, default=float), encoding="utf-8")
    return doc
