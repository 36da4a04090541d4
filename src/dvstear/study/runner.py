"""Running a participant's next step: a recorded trial (with the expert's ghosts where the schedule
says so), a break, or the NASA-TLX questionnaire.

What ``dvstear study next``, ``dvstear study simulate`` and the operator application share. The
step is the participant's next one in the study folder's schedule
(:meth:`~dvstear.study.folder.Study.next_step`); whether it shows AR follows from the participant's
group and the phase, never from an argument.

A trial:

1. ``trial_started`` is logged (synced) with the recording's name and this process's id, before
   anything is recorded, so a trial whose process dies is listed as interrupted and its recording
   kept (:meth:`~dvstear.study.folder.Study.trials`);
2. the recording (:class:`~dvstear.recording.session.RecordingSession`, the same as ``dvstear
   record``) starts on the start tap of the camera pedal and ends on the end tap (the twin's
   participant taps it as a participant does), its metadata naming the study, participant, step
   and attempt;
3. in a trial that shows AR, the expert's demonstration of the task (set once per task,
   :meth:`Study.set_demonstration`) plays over the live video as ghosts
   (:class:`~dvstear.playback.session.PlaybackSession`, the same as ``dvstear play``), reading
   the same robot stream as the recorder through a :class:`RobotTee`;
4. ``trial_done`` (or ``trial_interrupted`` with the reason) is logged when the recording is closed.

Nothing recorded is ever overwritten: a repeated trial gets the next attempt number.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dvstear.backends import Sources
from dvstear.chain import TaskCalibration
from dvstear.sources.base import Clock, RobotMessage, RobotSource
from dvstear.study.folder import Study, StudyError
from dvstear.study.protocol import Step

log = logging.getLogger(__name__)

__all__ = [
    "RobotTee",
    "Trial",
    "TrialOptions",
    "TrialResult",
    "calibrate_with",
    "run_break",
    "run_trial",
]


class RobotTee:
    """One robot stream read by several consumers (the recorder and the ghost player).

    Each :meth:`branch` is a :class:`RobotSource` that gets every message of the source, in order,
    whichever branch's read pulled it from the source. Single-threaded: the branches are read from
    one loop in turn. The source itself is started and stopped by its owner.
    """

    def __init__(self, source: RobotSource) -> None:
        self.source = source
        self._queues: list[collections.deque[RobotMessage]] = []

    def branch(self) -> RobotSource:
        q: collections.deque[RobotMessage] = collections.deque()
        self._queues.append(q)
        return _Branch(self, q)

    def drop(self, branch: RobotSource) -> None:
        """A branch that reads no more (its queue would grow for ever)."""
        if isinstance(branch, _Branch):
            self._queues = [q for q in self._queues if q is not branch._q]

    def _pull(self, timeout_s: float) -> None:
        msgs = self.source.read(timeout_s=timeout_s)
        for q in self._queues:
            q.extend(msgs)


class _Branch(RobotSource):
    def __init__(self, tee: RobotTee, queue: collections.deque[RobotMessage]) -> None:
        super().__init__()
        self._tee, self._q = tee, queue
        self.arms = tee.source.arms
        self.serials = tee.source.serials  # the same robot: a rig is checked against it

    @property
    def clock(self) -> Clock:
        return self._tee.source.clock

    def start(self) -> None:  # the tee's owner starts the source
        pass

    def stop(self) -> None:
        pass

    def _read(self, timeout_s: float) -> list[RobotMessage]:
        if not self._q:
            self._tee._pull(timeout_s)
        out = list(self._q)
        self._q.clear()
        return out

    def timing(self) -> dict[str, dict[str, float]]:
        return self._tee.source.timing()


@dataclass
class TrialOptions:
    """How a trial runs.

    ``pedal``: the pedal whose quick taps start and end the recording (the paper's: the camera
    pedal); ``max_duration_s``: the longest a trial may run; ``show_ar``: where the ghosts go in an
    AR trial: ``"source"`` (the source's AR output: ROS image topics for the console), ``"window"``,
    an MP4 path prefix, ``"caller"`` (the caller shows the frames :meth:`Trial.step_once` returns: the
    operator app), or ``None`` to skip the display (a simulated participant, who does not look:
    the trial is still logged as an AR trial). ``speed``: the ghosts' playback speed.
    """

    pedal: str | None = "camera"
    max_duration_s: float = 900.0
    show_ar: str | Path | None = "source"
    speed: float = 1.0
    record_video: bool = False
    on_event: Callable[[Any], None] | None = None
    extra_metadata: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TrialResult:
    step: Step
    attempt: int
    name: str
    path: Path
    status: str  # done, interrupted
    duration_s: float
    samples: dict[str, int]
    gaps: int
    ar_shown: bool
    playback: dict[str, Any] | None = None


def _trial_step(study: Study, participant: str) -> tuple[Step, int]:
    nxt = study.next_step(participant)
    if nxt is None:
        raise StudyError(f"{participant} has finished the session: no step is left")
    step, attempt = nxt
    if step.kind != "trial":
        raise StudyError(f"{participant}'s next step is {step.key} (a {step.kind}), not a trial")
    return step, attempt


Calibrate = Callable[[Sources], tuple[TaskCalibration, "dict[str, np.ndarray] | None"]]


def calibrate_with(rig: Any) -> Calibrate:
    """A trial's calibration: the task registered now with ``rig`` (None: the twin's oracle)."""

    def calibrate(s: Sources) -> tuple[TaskCalibration, dict[str, np.ndarray] | None]:
        from dvstear.calibration.session import calibrate_session

        session = calibrate_session(s, rig)
        return session.calibration, session.c_T_ck_right

    return calibrate


class Trial:
    """One trial of ``participant`` on ``sources`` (started), step by step: what :func:`run_trial` runs in
    a loop and the operator app steps from its engine (which hands it the video frames it reads).

    ``calibrate(sources)`` gives eq. 1's constants and the right eye's corrections (the rig's
    :func:`~dvstear.calibration.session.calibrate_session`, or the twin's oracle); it runs on its
    own branch of the robot stream, so a start tap made while the task is being registered still
    starts the trial. ``rig``: what the AR playback registers with (as ``dvstear play``; None: the
    twin's truth). ``oracle``: the calibration is the twin's truth (said in the recording's
    metadata, ``oracle_calibration``).
    """

    def __init__(
        self,
        study: Study,
        participant: str,
        sources: Sources,
        calibrate: Calibrate,
        options: TrialOptions | None = None,
        *,
        rig: Any = None,
        oracle: bool = False,
    ) -> None:
        self.study, self.participant, self.sources, self.calibrate = study, participant, sources, calibrate
        self.opts = opts = options or TrialOptions()
        self.rig, self.oracle = rig, oracle
        self.step, self.attempt = step, attempt = _trial_step(study, participant)
        if sources.task is not None and sources.task.name != step.task:
            raise StudyError(f"the source is set up for {sources.task.name}, the next trial is {step.task}")
        self.path = study.recording_path(participant, step, attempt)
        self.name = self.path.name
        self.demo = demo = study.demonstration(step.task) if step.ar else None
        if step.ar and demo is None:
            raise StudyError(
                f"{step.key} shows the expert's ghosts (group {study.group(participant)}), but the study has no "
                f"demonstration of {step.task}: set one with `dvstear study demo {study.path} {step.task} RECORDING`"
            )
        self.meta = {
            "study": {
                "folder": str(study.path),
                "participant": participant,
                "group": study.group(participant),
                "step": step.key,
                "attempt": attempt,
                "ar": step.ar,
                "demonstration": str(demo) if demo else None,
            },
            "oracle_calibration": oracle,
            **opts.extra_metadata,
        }
        self.state = "new"  # new -> waiting (for the start tap) -> recording -> closed
        self.session: Any = None
        self.playback: Any = None
        self.ar_shown = False
        self.status, self.reason, self.note = "done", "", ""
        self.result: TrialResult | None = None
        self._deadline_ns = 0

    def begin(self) -> None:
        """Calibrate (the task registered now), open the AR playback when the schedule shows it, log the start."""
        from dvstear.recording.session import RecordingSession

        sources, opts, step = self.sources, self.opts, self.step
        self.tee = tee = RobotTee(sources.robot)
        rec_sources = dataclasses.replace(sources, robot=tee.branch())  # from now on: nothing is missed
        cal_branch = tee.branch()
        calibration, c_T_ck_right = self.calibrate(dataclasses.replace(sources, robot=cal_branch))
        tee.drop(cal_branch)
        if step.ar and opts.show_ar is not None:
            self.playback = _playback(sources, tee, self.demo, self.rig, opts)
            self.ar_shown = True
        self.session = RecordingSession(
            rec_sources,
            calibration,
            self.path,
            duration_s=opts.max_duration_s,
            c_T_ck_right=c_T_ck_right,
            pedal_control=opts.pedal,
            record_video=opts.record_video,
            on_event=opts.on_event,
            extra_metadata=self.meta,
        )
        self.study.log(
            "trial_started",
            self.participant,
            step=step.key,
            attempt=self.attempt,
            recording=self.name,
            ar=step.ar,
            ar_shown=self.ar_shown,
            pid=os.getpid(),
            source=sources.kind,
        )
        now = sources.robot.clock.now_ns()
        self._deadline_ns = now + int(opts.max_duration_s * 1e9)
        if opts.pedal:
            self.state = "waiting"
            if opts.on_event is not None:
                from dvstear.recording.session import SessionEvent

                opts.on_event(
                    SessionEvent(
                        "waiting", now, f"waiting for a quick tap of the {opts.pedal} pedal to start the trial"
                    )
                )
        else:
            self.session.open(now)
            self.state = "recording"

    def step_once(self, frame: Any = None, timeout_s: float = 0.0, play: bool = True) -> Any:
        """Record what the sources have, and move the AR playback on: with ``frame`` (a caller that reads
        the video itself) the playback composites that frame and the pair shown is returned (None
        otherwise); ``play=False`` records only (the caller composites when its frames come)."""
        from dvstear.recording.session import SessionError

        s = self.session
        shown = None
        if self.state == "waiting":
            start = s.poll_start(timeout_s=timeout_s)
            if start is not None:
                s.open(start)
                self.state = "recording"
            elif s.robot.clock.now_ns() > self._deadline_ns:
                raise SessionError(f"no tap of the {self.opts.pedal} pedal within the duration; nothing recorded")
        elif self.state == "recording":
            s.step(timeout_s=timeout_s)
        if self.playback is not None and play:
            if frame is not None:
                shown = self.playback.player.process(frame)
            else:
                self.playback.player.step(timeout_s=0.0)
        return shown

    @property
    def done(self) -> bool:
        return self.state == "recording" and self.session.done

    def interrupt(self, reason: str) -> None:
        self.status, self.reason = "interrupted", reason

    def end(self) -> TrialResult:
        """Close the recording and the playback, log ``trial_done`` or ``trial_interrupted``; the result."""
        if self.result is not None:
            return self.result
        summary = None
        s = self.session
        rec = None if s is None else s.recorder
        if (
            self.status == "done"
            and self.opts.pedal
            and rec is not None
            and rec.segments_marked < len(rec.segment_names)
        ):
            self.note = f"no end tap within {self.opts.max_duration_s:.0f} s: ended there"
        play_doc: dict[str, Any] | None = None
        try:
            follow = None if self.playback is None or self.playback.follow is None else self.playback.follow.summary()
            if follow and s is not None and s.writer is not None:
                s.writer.update_metadata(follow_score=follow)  # the trial's score, in its own recording
            if rec is not None:
                summary = s.close()
        finally:
            self.state = "closed"
            if self.playback is not None:
                play_doc = self.playback.player.stats.summary()
                self.playback.close()
            duration = 0.0 if summary is None else (summary.end_ns - summary.start_ns) * 1e-9
            if summary is None and self.status == "done":
                self.status, self.reason = "interrupted", "nothing was recorded"
            event = "trial_done" if self.status == "done" else "trial_interrupted"
            self.study.log(
                event,
                self.participant,
                step=self.step.key,
                attempt=self.attempt,
                recording=self.name,
                duration_s=round(duration, 3),
                samples=None if summary is None else summary.samples,
                gaps=None if summary is None else len(summary.gaps),
                **({"reason": self.reason} if self.reason else {}),
                **({"note": self.note} if self.note else {}),
            )
        self.result = TrialResult(
            self.step,
            self.attempt,
            self.name,
            self.path,
            self.status,
            duration,
            {} if summary is None else summary.samples,
            0 if summary is None else len(summary.gaps),
            self.ar_shown,
            play_doc,
        )
        return self.result


def run_trial(
    study: Study,
    participant: str,
    sources: Sources,
    calibrate: Calibrate,
    options: TrialOptions | None = None,
    *,
    rig: Any = None,
    oracle: bool = False,
    stop: Callable[[], bool] | None = None,
) -> TrialResult:
    """Record ``participant``'s next trial from ``sources`` (started): a :class:`Trial` from its start
    tap to its end tap. ``stop``: polled between steps; True ends the trial early (it is then
    ``interrupted``)."""
    trial = Trial(study, participant, sources, calibrate, options, rig=rig, oracle=oracle)
    trial.begin()
    try:
        while not trial.done:
            if stop is not None and stop():
                trial.interrupt("stopped by the coordinator")
                break
            trial.step_once(timeout_s=0.01 if trial.playback is not None else 0.05)
    except BaseException as exc:
        trial.interrupt(f"{type(exc).__name__}: {exc}")
        trial.end()
        raise
    result = trial.end()
    if result.status == "interrupted" and trial.reason == "nothing was recorded":
        raise StudyError(f"{trial.name}: nothing was recorded")
    return result


def _playback(sources: Sources, tee: RobotTee, demo: Path | None, rig: Any, opts: TrialOptions) -> Any:
    from dvstear.playback.session import PlaybackOptions, PlaybackSession
    from dvstear.recording.reader import read_recording

    assert demo is not None
    show = opts.show_ar
    popts = PlaybackOptions(speed=opts.speed, loop=True, publish=show == "source", window=show == "window")
    popts.fps = float(getattr(sources.video, "rate_hz", popts.fps))  # a file plays at the camera's rate
    if show not in ("source", "window", "caller"):
        popts.out = Path(str(show))
    play_sources = dataclasses.replace(sources, robot=tee.branch())
    return PlaybackSession(play_sources, read_recording(demo), rig, popts)


def run_break(
    study: Study,
    participant: str,
    wait: bool = True,
    tick: Callable[[float, float], None] | None = None,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> Step:
    """The participant's next step, a break: wait its minutes (``tick(remaining_s, total_s)`` about
    every second), then log it done. ``wait=False`` logs it at once, marked as not waited (a
    simulated participant)."""
    nxt = study.next_step(participant)
    if nxt is None or nxt[0].kind != "break":
        raise StudyError(f"{participant}'s next step is not a break")
    step = nxt[0]
    total = step.minutes * 60.0
    study.log("break_started", participant, step=step.key, minutes=step.minutes)
    if wait:
        end = clock() + total
        while (left := end - clock()) > 0:
            if tick is not None:
                tick(left, total)
            sleep(min(1.0, left))
    study.log("break_done", participant, step=step.key, waited=wait)
    return step
