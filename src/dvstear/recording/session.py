"""A recording session: the recording, with eq. 1's constants from the session's calibration.

The calibration of a session (the task registered now, with a rig or the twin's oracle) is
:func:`dvstear.calibration.session.calibrate_session`. :class:`RecordingSession` is the whole session the CLI, the
evaluation, the study and the UI run: wait for the start pedal (if asked), the collision sensor's
handshake, the loop, the segment marks, the timing statistics and a clean close, reporting what
happens as :class:`SessionEvent` objects instead of printing.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dvstear.chain import TaskCalibration
from dvstear.errors import DvstearError
from dvstear.recording.recorder import Recorder, RecorderStats, recording_metadata
from dvstear.recording.writer import RecordingWriter
from dvstear.sources.base import ArmState, ButtonEvent, RobotMessage, RobotSource
from dvstear.sources.bundle import Sources

log = logging.getLogger(__name__)

__all__ = [
    "RecordingSession",
    "SessionError",
    "SessionEvent",
    "SessionSummary",
    "bag_path",
]


class SessionError(DvstearError):
    """A recording session could not start or run (no start tap, no robot data...)."""


def bag_path(out: str | Path) -> Path:
    """``run1.mcap`` -> the bag folder ``run1/`` (holding ``run1.mcap``); a folder name stays as it is."""
    p = Path(out)
    return p.with_suffix("") if p.suffix == ".mcap" else p


class _Prepended(RobotSource):
    """``source`` with messages already read from it handed out first (those after the start tap)."""

    def __init__(self, source: RobotSource, first: list[RobotMessage]) -> None:
        super().__init__()
        self.source, self._first = source, list(first)
        self.serials = source.serials

    @property
    def clock(self) -> Any:
        return self.source.clock

    def start(self) -> None:
        self.source.start()

    def stop(self) -> None:
        self.source.stop()

    def _read(self, timeout_s: float) -> list[RobotMessage]:
        if self._first:
            out, self._first = self._first, []
            return out + self.source.read(timeout_s=0.0)
        return self.source.read(timeout_s)

    def timing(self) -> dict[str, dict[str, float]]:
        return self.source.timing()

    def latest(self, arm: str) -> ArmState | None:
        return self.source.latest(arm)


@dataclass(frozen=True)
class SessionEvent:
    """What a session reports: ``waiting`` (for the start pedal), ``started``, ``progress`` (about
    once a second), ``segment`` (a mark), ``sensor`` (the collision sensor's state), ``gap`` (a
    stream went silent or bad), ``closed`` (the recording is complete on disk)."""

    kind: str
    stamp_ns: int
    message: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass
class SessionSummary:
    """A closed recording: where it is, what it holds."""

    path: Path
    start_ns: int
    end_ns: int
    samples: dict[str, int]
    gaps: list[dict[str, Any]]
    segments: list[str]
    timing: dict[str, dict[str, float]]
    video_frames: int = 0
    #: why a stream covers less than the duration asked (empty: each covers it), also in the metadata
    shortfalls: list[str] = field(default_factory=list)

    @property
    def mcap(self) -> Path:
        return self.path / f"{self.path.name}.mcap"


class RecordingSession:
    """One recording from opened :class:`~dvstear.backends.Sources`.

    Parameters
    ----------
    sources: started sources (the robot is read; the video too with ``record_video``).
    calibration: eq. 1's constants (:func:`session_calibration`).
    out: recording name (``run1.mcap`` or a bag folder ``run1``); never overwritten.
    duration_s: the longest the recording runs (from its start).
    pedal_control: ``camera`` or ``clutch``: wait for a quick tap of it to start; taps mark
        ``half_way`` and ``end``, and the end tap stops the recording.
    segments_by: a pedal whose quick taps mark ``start``, ``half_way``, ``end`` (recording runs anyway).
    stale_s: a stream silent this long is recorded as a gap.
    collision_port: the collision sensor's serial port (with the twin: its emulated Arduino by default).
    record_video: also record the stereo video (JPEG ``CompressedImage``).
    collision: read the collision sensor (the twin's emulated one for a wire chaser, or ``collision_port``).
    on_event: called with each :class:`SessionEvent`.
    """

    SENSOR_WAIT_S = 3.0

    def __init__(
        self,
        sources: Sources,
        calibration: TaskCalibration,
        out: str | Path,
        *,
        duration_s: float,
        c_T_ck_right: dict[str, np.ndarray] | None = None,
        pedal_control: str | None = None,
        segments_by: str | None = None,
        stale_s: float = 0.1,
        collision_port: str | None = None,
        record_video: bool = False,
        collision: bool = True,
        on_event: Callable[[SessionEvent], None] | None = None,
        extra_metadata: dict[str, Any] | None = None,
    ) -> None:
        if not duration_s > 0:
            raise SessionError(f"the duration must be positive, got {duration_s}")
        for name, value in (("pedal_control", pedal_control), ("segments_by", segments_by)):
            if value not in (None, "camera", "clutch"):
                raise SessionError(f"{name} must be camera or clutch, got {value!r}")
        if sources.task is None:
            raise SessionError("the sources have no task: give the task being recorded")
        if record_video and sources.video is None:
            raise SessionError(f"the {sources.kind} source has no video to record")
        self.sources, self.cal, self.path = sources, calibration, bag_path(out)
        self.duration_ns = int(duration_s * 1e9)
        self.c_T_ck_right = c_T_ck_right
        self.pedal_control, self.segments_by = pedal_control, segments_by
        self.stale_s, self.collision_port, self.record_video = stale_s, collision_port, record_video
        self.collision = collision
        self.on_event = on_event or (lambda e: None)
        self.extra_metadata = extra_metadata or {}
        self.recorder: Recorder | None = None
        self.writer: RecordingWriter | None = None
        self.start_ns = 0
        self.end_ns = 0
        self.video_frames = 0
        self.stop_requested = False
        self._emitter: Any = None
        self._sensor: Any = None
        self._last_report = 0
        self._gaps_seen = 0
        self._closed = False
        self._after_start: list[RobotMessage] = []

    @property
    def robot(self) -> RobotSource:
        return self.sources.robot

    def _emit(self, kind: str, message: str, **data: Any) -> None:
        self.on_event(SessionEvent(kind, self.robot.clock.now_ns(), message, data))

    # --- the steps, for a caller with its own loop (the UI) -----------------------------------

    def wait_for_start(self) -> int:
        """With ``pedal_control``: wait (up to the duration) for the start tap; returns the start stamp."""
        now = self.robot.clock.now_ns()
        if not self.pedal_control:
            return now
        self._emit("waiting", f"waiting for a quick tap of the {self.pedal_control} pedal to start recording")
        deadline = now + self.duration_ns
        while self.robot.clock.now_ns() < deadline and not self.stop_requested:
            if (start := self.poll_start(timeout_s=0.05)) is not None:
                return start
        raise SessionError(f"no tap of the {self.pedal_control} pedal within the duration; nothing recorded")

    def poll_start(self, timeout_s: float = 0.0) -> int | None:
        """One look for the start tap of ``pedal_control`` (for a caller with its own loop): its stamp, or None.

        What came after the tap in the same read is kept for the recording (a caller busy for
        seconds before it looked reads them all at once: they are the recording's first samples)."""
        msgs = self.robot.read(timeout_s=timeout_s)
        for i, m in enumerate(msgs):
            if isinstance(m, ButtonEvent) and m.button == self.pedal_control and m.state == 2:
                self._after_start = list(msgs[i + 1 :])
                return m.stamp_ns
        return None

    def mark(self, stamp_ns: int | None = None) -> str | None:
        """Mark the next segment now (a button in the UI; the same as a quick pedal tap). Returns its
        name, or None when every segment is marked. With ``pedal_control`` the end mark ends the recording."""
        rec = self.recorder
        if rec is None or self._closed or rec.segments_marked >= len(rec.segment_names):
            return None
        name = rec.segment_names[rec.segments_marked]
        rec.mark_segment(name, self.robot.clock.now_ns() if stamp_ns is None else stamp_ns)
        rec.segments_marked += 1
        self._emit("segment", f"segment {name}", name=name)
        return name

    def open(self, start_ns: int) -> None:
        """Create the recording (metadata first), connect the collision sensor, mark the start."""
        s = self.sources
        assert s.task is not None
        self.start_ns = start_ns
        meta = recording_metadata(
            self.cal, s.task.raw, s.tools, s.setup_name, start_ns, self.c_T_ck_right, serials=s.robot.serials
        )
        meta.update(self.extra_metadata)
        meta["source"] = s.kind
        if s.twin is not None:  # what a figure made from this recording was measured on
            meta["twin"] = s.twin.describe()
        video_rig = s.rig_name if self.record_video else None
        self.writer = RecordingWriter(self.path, s.psms, meta, video_rig=video_rig)
        self._connect_sensor()
        button = self.pedal_control or self.segments_by
        source: RobotSource = self.robot
        if self._after_start:
            source = _Prepended(self.robot, self._after_start)
            self._after_start = []
        self.recorder = Recorder(
            source,
            self.writer,
            self.cal,
            s.task.name,
            s.psms,
            stale_s=self.stale_s,
            collision=self._sensor,
            segment_button=button,
            start_ns=start_ns,
        )
        if self.pedal_control:
            self.recorder.mark_segment("start", start_ns)  # the tap that started the recording
            self.recorder.segments_marked = 1
        elif self.segments_by is None:
            self.recorder.mark_segment("start", start_ns)
        self._last_report = start_ns
        self._emit("started", f"recording to {self.path}", path=str(self.path))

    def _connect_sensor(self) -> None:
        if not self.collision:
            return
        s = self.sources
        from dvstear.recording.collision_sensor import CollisionSensor

        now_ns = self.robot.clock.now_ns
        if s.collision_circuit is not None:
            # the twin's circuit on a pseudo-terminal, read by the same code as a real Arduino
            self._emitter = s.collision_circuit(now_ns).start()
            self._sensor = CollisionSensor(
                self.collision_port or self._emitter.port, now_ns=now_ns, millis_on_clock=not self.collision_port
            ).start()
        elif self.collision_port:
            self._sensor = CollisionSensor(self.collision_port, now_ns=now_ns).start()
        if self._sensor is None:
            return
        deadline = time.monotonic() + self.SENSOR_WAIT_S
        while not self._sensor.connected and time.monotonic() < deadline:
            time.sleep(0.02)
        if self._sensor.connected:
            self._emit("sensor", "collision sensor connected", connected=True)
        else:
            self._emit(
                "sensor",
                "the collision sensor is not answering; recording without it (a gap is recorded)",
                connected=False,
            )

    @property
    def done(self) -> bool:
        """The duration has passed, the end tap came, or a stop was asked for."""
        if self.stop_requested or self.recorder is None:
            return True
        if self.robot.clock.now_ns() >= self.start_ns + self.duration_ns:
            return True
        return bool(self.pedal_control and self.recorder.segments_marked >= len(self.recorder.segment_names))

    def step(self, timeout_s: float = 0.05) -> None:
        """Record what the sources have now."""
        rec = self.recorder
        assert rec is not None and self.writer is not None, "open() the session first"
        marked = rec.segments_marked
        self._pace_twin_sensor()
        rec.step(timeout_s=timeout_s)
        if self.record_video:
            video = self.sources.require_video()
            while (frame := video.read(timeout_s=0.0)) is not None:
                if frame.stamp_ns >= self.start_ns:
                    self.writer.write_stereo(
                        frame.stamp_ns, frame.left, frame.right, (frame.left_camera, frame.right_camera)
                    )
                    self.video_frames += 1
        for name in rec.segment_names[marked : rec.segments_marked]:
            self._emit("segment", f"segment {name}", name=name)
        for g in rec.stats.gaps[self._gaps_seen :]:
            self._emit("gap", f"gap in {g['stream']}: {g['reason']}", **g)
        self._gaps_seen = len(rec.stats.gaps)
        now = self.robot.clock.now_ns()
        if now - self._last_report >= 1_000_000_000:
            self._last_report = now
            # what is on disk, not what the clock says: a reader can rely on it after a crash
            saved = max(self.writer.flushed_ns, self.start_ns)
            self._emit(
                "progress",
                f"recorded up to {saved} ns ({(saved - self.start_ns) * 1e-9:.1f} s)",
                elapsed_s=(now - self.start_ns) * 1e-9,
                saved_until_ns=saved,
                samples=dict(rec.stats.samples),
            )

    def _pace_twin_sensor(self, lag_ns: int = 500_000_000, wait_s: float = 5.0) -> None:
        """The twin in simulated time waits for its emulated Arduino.

        The emulator is a thread of this process computing the ring-wire contact for every 10 ms of
        the twin's time; a twin faster than that thread would outrun it and leave holes that no real
        run has. Simulated time is the twin's to give: it moves on once the sensor's lines are within
        ``lag_ns`` of it (bounded by ``wait_s`` of wall time, after which the hole is recorded as it is).
        """
        if self._emitter is None or self._sensor is None or self.robot.clock.live:
            return
        deadline = time.monotonic() + wait_s
        now = self.robot.clock.now_ns()
        self._emitter.poke()
        while time.monotonic() < deadline and self._sensor.connected:
            if self._emitter.behind_ns <= lag_ns and self._sensor.last_ns >= now - 2 * lag_ns:
                return
            time.sleep(0.001)

    def close(self) -> SessionSummary:
        """Mark the end, write the timing statistics, close the file and the sensor (safe to call twice)."""
        rec = self.recorder
        if rec is None or self._closed:
            raise SessionError("the session is not open")
        self._closed = True
        try:
            # what the source has up to now: a reader paused just before the close (another thread
            # holding the GIL, a slow disk) leaves no stale gap at the end that its samples would fill
            rec.step(timeout_s=0.0)
        except Exception:
            log.exception("reading the last samples before the close")
        now = self.robot.clock.now_ns()
        self.end_ns = now
        timing: dict[str, dict[str, float]] = {}
        if self._sensor is not None and self._sensor.millis_on_clock:
            # the twin's emulated sensor may trail a twin that runs faster than real time: let it
            # catch up with the end (bounded), so /collision covers the whole recording
            deadline = time.monotonic() + 5.0
            while self._sensor.connected and self._sensor.last_ns < now - 10_000_000 and time.monotonic() < deadline:
                time.sleep(0.01)
        shortfalls = self._shortfalls(rec.stats, now)
        for text in shortfalls:
            self._emit("shortfall", text)
        try:
            if shortfalls:
                rec.writer.update_metadata(shortfall=shortfalls)
            if self.segments_by is None and self.pedal_control is None:
                rec.mark_segment("end", now)
            timing = self.robot.timing()
            if timing:
                rec.writer.write_json("/dvstear/timing", now, timing)
        finally:
            rec.close()
            if self._sensor is not None:
                self._sensor.stop()
            if self._emitter is not None:
                self._emitter.stop()
        stats: RecorderStats = rec.stats
        summary = SessionSummary(
            self.path,
            self.start_ns,
            now,
            dict(stats.samples),
            list(stats.gaps),
            [],
            timing,
            self.video_frames,
            shortfalls,
        )
        self._emit("closed", f"wrote {summary.mcap}", path=str(summary.mcap))
        return summary

    #: a stream may start and end this much inside the duration without a word (one stale period)
    SHORTFALL_S = 0.25

    def _shortfalls(self, stats: RecorderStats, end_ns: int) -> list[str]:
        """Each arm that covers less of the duration than asked, and why (its first valid sample came
        late, its last early, gaps inside). Only for a recording that ran its duration (a stop or the
        end tap make it as long as it was meant to be)."""
        if self.stop_requested or self.pedal_control or end_ns < self.start_ns + self.duration_ns:
            return []
        asked_s, slack = self.duration_ns * 1e-9, int(self.SHORTFALL_S * 1e9)
        out = []
        for arm in ("ECM", *self.sources.psms):
            span = stats.span_ns.get(arm)
            if span is None:
                out.append(f"{arm}: no valid sample in the {asked_s:.1f} s asked")
                continue
            missing = [g for g in stats.gaps if g.get("stream") == arm]
            covered = span[1] - span[0] - sum(int(g["end_ns"]) - int(g["start_ns"]) for g in missing)
            if covered >= self.duration_ns - 2 * slack:
                continue
            why = []
            if span[0] - self.start_ns > slack:
                why.append(f"its first valid sample came {(span[0] - self.start_ns) * 1e-9:.1f} s after the start")
            if end_ns - span[1] > slack:
                why.append(f"its last {(end_ns - span[1]) * 1e-9:.1f} s before the end")
            if missing:
                why.append(f"{len(missing)} gaps inside (see `dvstear info`)")
            out.append(
                f"{arm}: {covered * 1e-9:.1f} s of the {asked_s:.1f} s asked: "
                + ("; ".join(why) or "samples missing")
                + " (a source that started late, or a machine too busy to keep up)"
            )
        return out

    def run(self) -> SessionSummary:
        """The whole session: wait for the start, record until done, close (also on an exception)."""
        start = self.wait_for_start()
        self.open(start)
        try:
            while not self.done:
                self.step()
        finally:
            summary = self.close()
        return summary
