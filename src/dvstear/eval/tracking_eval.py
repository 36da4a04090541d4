"""``dvstear eval tracking``: the three ``--ecm-tracking`` modes on the same frames, markers partly hidden.

A recording is replayed over another setup of the twin as in ``dvstear eval ghost`` (the task
registered with the rig, the endoscope moved twice by the operator during the playback), but the
frames are rendered and kept: the markers are what the visual modes read. Instruments hide markers
as they pass: here shaft-like dark bars are laid across a random share (``occlusion``) of the
markers in view, a new draw every 1.5 s, in both eyes where the true cameras see them (a fixed,
seeded pattern, the same for every mode). Each mode then tracks the task over the same frames and
the ghosts are scored against the expert's true instruments (:func:`ghost_errors`), with the
jitter: the RMS frame-to-frame change of the ghost tip's image error in the left eye (px).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dvstear.backends import SourceConfig, open_sources
from dvstear.calibration.rig import Rig
from dvstear.calibration.session import session_calibration
from dvstear.camera.model import for_video
from dvstear.eval.ghost_accuracy import ghost_errors, summary
from dvstear.eval.ghost_eval import GhostEvalConfig, expert_twin, novice_twin
from dvstear.geometry.transforms import rotation_angle_between, transform_points
from dvstear.playback.player import EcmTrack
from dvstear.playback.trajectory import GhostTrajectory
from dvstear.recording.reader import read_recording
from dvstear.registration.tracking import ECM_TRACKING, TaskTracker
from dvstear.sim.twin import TwinTruth
from dvstear.sources.base import ArmState
from dvstear.tasks.definition import TaskDefinition

__all__ = ["TrackingEvalConfig", "eval_tracking", "occlude_markers"]


@dataclass(frozen=True)
class TrackingEvalConfig:
    setup: str = "B"
    seed: int = 1
    errors: str = "realistic"
    seconds: float = 20.0
    fps: float = 10.0
    #: share of the markers in view hidden by an instrument at any time
    occlusion: float = 0.4
    modes: tuple[str, ...] = ECM_TRACKING


def occlude_markers(
    images: tuple[Any, Any], truth: TwinTruth, task: TaskDefinition, seen_ns: int, hidden: list[int]
) -> None:
    """Dark shaft-like bars across the markers ``hidden``, where the true cameras see them (in place)."""
    for img, c_T_s, cam in (
        (images[0], truth.lc_T_s(seen_ns), truth.stereo.left),
        (images[1], truth.rc_T_s(seen_ns), truth.stereo.right),
    ):
        for mid in hidden:
            m = task.markers[mid]
            pts = transform_points(c_T_s, m.corners_s)
            if np.any(pts[:, 2] <= 0):
                continue
            px = cam.project(pts)
            a, b = 0.5 * (px[0] + px[3]), 0.5 * (px[1] + px[2])  # across the marker, through its centre
            side = float(np.linalg.norm(px[0] - px[1]))
            width = max(2, int(0.5 * side))
            d = (b - a) / max(np.linalg.norm(b - a), 1e-9)
            p0, p1 = a - d * 0.6 * side, b + d * 0.6 * side
            cv2.line(img, tuple(int(v) for v in p0), tuple(int(v) for v in p1), (28, 30, 32), width, cv2.LINE_AA)


def eval_tracking(
    rig: Rig, recording: str | Path, cfg: TrackingEvalConfig, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    say = progress or (lambda _m: None)
    rec = read_recording(recording)
    expert = expert_twin(rec)
    traj = GhostTrajectory.from_recording(rec)
    gcfg = GhostEvalConfig(setup=cfg.setup, seed=cfg.seed, errors=cfg.errors, fps=cfg.fps)
    width, height = (min(v, w) for v, w in zip(rig.camera("left").size, (640, 360), strict=True))
    novice = novice_twin(expert, gcfg, cfg.seconds, (width, height))
    cams = (rig.camera("left"), rig.camera("right"))
    cams = for_video(cams, (width, height))
    latency = rig.video_latency_ns() if rig.has_video_latency() else 0
    truth, task = novice.evaluation(), novice.task
    rng = np.random.default_rng([cfg.seed, 37])
    n = int(cfg.seconds * cfg.fps)
    say(f"setup {cfg.setup}: registering the task, then rendering {n} frames ({width}x{height})")
    frames: list[tuple[int, Any, Any, Any]] = []
    with open_sources("sim", SourceConfig(twin=novice, video_fps=cfg.fps)) as src:
        cal, _ = session_calibration(rig, src.robot, src.require_video(), task, src.psms, src.tools)
        video, ecm = src.require_video(), EcmTrack()
        hidden: list[int] = []
        window = -1
        while len(frames) < n:
            f = video.read(timeout_s=5.0)
            if f is None:
                break
            want = f.stamp_ns - latency
            for _ in range(200):  # the ECM's samples up to the frame (to interpolate)
                if ecm.last_stamp_ns >= want:
                    break
                for m in src.robot.read(timeout_s=0.05):
                    if isinstance(m, ArmState):
                        ecm.add(m)
            T = ecm.at(want)
            if T is None:
                continue
            if not frames or (f.stamp_ns - frames[0][0]) // 1_500_000_000 != window:
                window = (f.stamp_ns - frames[0][0]) // 1_500_000_000 if frames else 0
                hidden = [mid for mid in sorted(task.markers) if rng.random() < cfg.occlusion]
            left, right = f.left.copy(), f.right.copy()
            occlude_markers((left, right), truth, task, truth.capture_ns(f.stamp_ns), hidden)
            frames.append((f.stamp_ns, left, right, T))
    if not frames:
        raise RuntimeError("the twin's video gave no frame")
    first = frames[0][0]
    played = [(t, traj.start_ns + (t - first), T) for t, _, _, T in frames]
    reg_true = truth.cart_T_ecm(truth.capture_ns(first))
    rotation = max(
        float(np.degrees(rotation_angle_between(reg_true[:3, :3], truth.cart_T_ecm(truth.capture_ns(t))[:3, :3])))
        for t, _, _, _ in frames
    )
    doc: dict[str, Any] = {
        "modes": {},
        "setup": cfg.setup,
        "seed": cfg.seed,
        "errors": cfg.errors,
        "occlusion": cfg.occlusion,
        "frames": len(frames),
        "ecm_rotation_deg": rotation,
        "recording": str(rec.path),
        "rig": str(rig.path),
    }
    for mode in cfg.modes:
        say(f"{mode} tracking")
        tracker = TaskTracker(cal, cams, task, mode)
        views = []
        for _t, left, right, T in frames:
            tracker.update(left, right, T)
            views.append(tracker.views(T))
        errs = ghost_errors(traj, cal, cams, expert.evaluation(), truth, played, views=views)
        s = summary(errs)
        doc["modes"][mode] = {
            "tip_error_mm": s["tip_error_mm"],
            # the part the tracking can change: where the ghost is drawn against the recorded pose
            "playback_error_mm": {p: v["playback"] for p, v in s["tip_error_split_mm"].items()},
            "image_error_px": {p: v["left"] for p, v in s["image_error_px"].items()},
            "jitter_px": {p: errs.jitter_px(p) for p in errs.tip_mm},
            "tracking": tracker.stats.summary(),
        }
    return doc
