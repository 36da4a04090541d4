"""``dvstear eval follow``: live follow scoring against a novice whose lag and offset are known.

The twin's ``follower`` (:func:`dvstear.sim.expert.follower`) performs the recording's own expert
run ``lag`` seconds behind the playback and ``offset`` off in the task frame, with tremor, on
another setup of the same robot, the endoscope moving as a surgeon moves it. The task is
registered with the rig (as ``dvstear play`` does), the ghost's clock starts with the follower's
run, and every live sample goes through the scorer exactly as in a playback
(:class:`~dvstear.playback.follow.FollowScorer`). What the scorer finds is compared with what the
follower was made to do, and with the truth: the distance between the follower's true jaw tip and
the expert's true one ``lag`` earlier.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dvstear.backends import SourceConfig, open_sources
from dvstear.calibration.rig import Rig
from dvstear.calibration.session import session_calibration
from dvstear.eval.ghost_eval import camera_moves, expert_twin, novice_session_rig
from dvstear.playback.follow import FollowScorer
from dvstear.playback.player import EcmTrack
from dvstear.playback.trajectory import GhostTrajectory
from dvstear.recording.reader import read_recording
from dvstear.sim.endoscope import EndoscopeConfig
from dvstear.sim.errors import ErrorModel
from dvstear.sim.expert import follower
from dvstear.sim.twin import DVRKTwin
from dvstear.sources.base import ArmState

__all__ = ["FollowEvalConfig", "eval_follow"]


@dataclass(frozen=True)
class FollowEvalConfig:
    setup: str = "B"
    lag_s: float = 0.8
    offset_mm: tuple[float, float, float] = (3.0, 0.0, 0.0)
    errors: str = "realistic"
    seconds: float = 20.0
    ecm_moves: bool = True
    fps: float = 10.0
    #: the follower's session makes its own API correction first (its setup joints' errors are its own)
    novice_api: bool = True


def eval_follow(
    rig: Rig, recording: str | Path, cfg: FollowEvalConfig, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    say = progress or (lambda _m: None)
    rec = read_recording(recording)
    expert = expert_twin(rec)
    traj = GhostTrajectory.from_recording(rec)
    offset = tuple(v * 1e-3 for v in cfg.offset_mm)
    width, height = (min(v, w) for v, w in zip(rig.camera("left").size, (640, 360), strict=True))
    moves = camera_moves(cfg.seconds, np.random.default_rng([expert.seed, 31]), start_s=2.0) if cfg.ecm_moves else ()
    novice = DVRKTwin(
        task=expert.task,
        setup=cfg.setup,
        seed=expert.seed,  # the expert's own run, followed
        performer=follower(cfg.lag_s, offset),  # type: ignore[arg-type]
        error_model=ErrorModel.profile(cfg.errors),
        endoscope=EndoscopeConfig(width=width, height=height),
        ecm_moves=moves,
        robot_seed=expert.robot_seed,
    )
    say(f"setup {cfg.setup}: registering the task, then {cfg.seconds:g} s of a follower {cfg.lag_s:g} s behind")
    session_rig = novice_session_rig(rig, novice, say) if cfg.novice_api else rig
    with open_sources("sim", SourceConfig(twin=novice, video_fps=cfg.fps)) as src:
        cal, _ = session_calibration(session_rig, src.robot, src.require_video(), novice.task, src.psms, src.tools)
        psms = tuple(p for p in src.psms if p in traj.tracks)
        scorer = FollowScorer(traj, cal, psms)
        ecm = EcmTrack()
        start = src.robot.clock.now_ns()
        end = start + int(cfg.seconds * 1e9)

        def rec_at(stamp_ns: int) -> int:
            # the ghost's clock starts with the follower's run: recording time = expert epoch + run time
            return expert.epoch_ns + (stamp_ns - novice.epoch_ns)

        pending: list[ArmState] = []
        while src.robot.clock.now_ns() < end:
            for m in src.robot.read(timeout_s=0.5):
                if not isinstance(m, ArmState) or not m.valid:
                    continue
                ecm.add(m)
                if m.arm != "ECM" and m.stamp_ns >= start:
                    pending.append(m)
            keep = []
            for m in pending:  # a sample once the ECM track reaches it (interpolated, as the player does)
                if ecm.last_stamp_ns < m.stamp_ns:
                    keep.append(m)
                    continue
                T = ecm.at(m.stamp_ns)
                if T is not None:
                    scorer.add(m.arm, m.stamp_ns, rec_at(m.stamp_ns), T, m.measured_cp, m.joint_positions)
            pending = keep
    truth_n, truth_e = novice.evaluation(), expert.evaluation()
    doc: dict[str, Any] = {
        "follow": scorer.summary(),
        "true_lag_s": cfg.lag_s,
        "true_offset_mm": float(np.linalg.norm(cfg.offset_mm)),
        "setup": cfg.setup,
        "errors": cfg.errors,
        "ecm_moved": bool(moves),
        "novice_api_correction": cfg.novice_api,
        "seconds": cfg.seconds,
        "recording": str(rec.path),
        "rig": str(rig.path),
        "true_error_mm": {},
    }
    for psm in scorer.psms:
        tip = scorer.tip_psm[psm]
        d = [
            np.linalg.norm(
                (truth_n.s_T_psm(psm, t) @ tip)[:3] - (truth_e.s_T_psm(psm, rec_at(t) - int(cfg.lag_s * 1e9)) @ tip)[:3]
            )
            * 1e3
            for t, _, _ in scorer.samples[psm]
        ]
        doc["true_error_mm"][psm] = float(np.mean(d)) if d else float("nan")
    return doc
