"""The twin as a backend: a :class:`RobotSource` at 100 Hz and a :class:`VideoSource` at 30 Hz.

With the default :class:`~dvstear.sources.base.ManualClock` everything is deterministic: data are
produced for the stamps up to the clock's time, and advancing the clock (or reading with a
timeout) moves simulated time on. With a :class:`~dvstear.sources.base.MonotonicClock` the twin
runs in real time, stamped on the live clock, like a robot.
"""

from __future__ import annotations

import heapq
import itertools

import numpy as np

from dvstear.sim.twin import DVRKTwin
from dvstear.sources.base import (
    ButtonEvent,
    Clock,
    ManualClock,
    MonotonicClock,
    RobotMessage,
    RobotSource,
    SourceError,
    StereoFrame,
    StreamTiming,
    VideoSource,
)

__all__ = ["SimRobotSource", "SimVideoSource"]

#: robot ticks computed at once (0.25 s at 100 Hz): the twin's messages are batched arrays
TICKS_PER_BATCH = 25


class SimRobotSource(RobotSource):
    """Reported kinematics of the twin's ECM, PSM1 and PSM3, and its console buttons."""

    def __init__(self, twin: DVRKTwin, clock: Clock | None = None, rate_hz: float = 100.0) -> None:
        super().__init__()
        self.twin = twin
        self._clock = clock or ManualClock(twin.epoch_ns)
        self.rate_hz = float(rate_hz)
        self.period_ns = round(1e9 / self.rate_hz)
        self.arms = ("ECM", *twin.psm_names)
        self._next = 0
        self._buttons_pending: list[tuple[int, int, RobotMessage]] = []
        self._tap_order = itertools.count(1 << 40)
        self._started = False
        self._timing = StreamTiming()
        self._batch: list[dict[str, RobotMessage]] = []
        self._batch_first = 0

    @property
    def clock(self) -> Clock:
        return self._clock

    def start(self) -> None:
        if self._started:
            return
        if isinstance(self._clock, MonotonicClock):
            self.twin.epoch_ns = self._clock.now_ns()  # the run starts now, on the live clock
        self._buttons_pending = [(e.stamp_ns, i, e) for i, e in enumerate(self.twin.button_events())]
        heapq.heapify(self._buttons_pending)
        self._next = max(0, -(-(self._clock.now_ns() - self.twin.epoch_ns) // self.period_ns))
        self._batch = []  # computed for the epoch of an earlier start
        self._started = True

    def stop(self) -> None:
        self._started = False

    def tap(self, button: str = "camera", stamp_ns: int | None = None) -> int:
        """A quick tap of a console pedal from outside the twin's script (the operator app's pedal
        button on the twin, a test): pressed, quick tap, released, as the console publishes them,
        delivered with the next kinematic sample at or after ``stamp_ns`` (default now). Returns the
        tap's stamp."""
        if button not in ("camera", "clutch"):
            raise SourceError(f"the twin's console has no pedal {button!r} (camera or clutch)")
        a = int(self._clock.now_ns() if stamp_ns is None else stamp_ns)
        for dt, state in ((0, 1), (150_000_000, 2), (150_000_001, 0)):
            # after the script's events of the same stamp (their order numbers are smaller)
            heapq.heappush(self._buttons_pending, (a + dt, next(self._tap_order), ButtonEvent(button, a + dt, state)))
        return a + 150_000_000

    def _read(self, timeout_s: float) -> list[RobotMessage]:
        if not self._started:
            raise SourceError("the simulated robot source is not started (use start() or a with block)")
        # wait (real time) or move simulated time on (manual clock), within the timeout
        if not self._clock.wait_until(self.twin.epoch_ns + self._next * self.period_ns, timeout_s):
            return []
        now = self._clock.now_ns()
        out: list[RobotMessage] = []
        while self.twin.epoch_ns + self._next * self.period_ns <= now:
            stamp = self.twin.epoch_ns + self._next * self.period_ns
            while self._buttons_pending and self._buttons_pending[0][0] <= stamp:
                out.append(heapq.heappop(self._buttons_pending)[2])
            tick = self._tick(self._next)
            for arm in self.arms:
                out.append(tick[arm])
                self._timing.note(f"/{arm}/measured_cp", stamp, now, self.period_ns)
            self._next += 1
        return out

    def _tick(self, n: int) -> dict[str, RobotMessage]:
        """Tick ``n``'s messages, computed :data:`TICKS_PER_BATCH` ticks ahead at a time (each
        message is a pure function of its stamp and number, so computing ahead changes nothing)."""
        first = self._batch_first
        if not first <= n < first + len(self._batch):
            samples = np.arange(n, n + TICKS_PER_BATCH)
            arms = self.twin.reported_arms(self.twin.epoch_ns + samples * self.period_ns, samples)
            self._batch = [{arm: arms[arm][i] for arm in self.arms} for i in range(samples.size)]
            self._batch_first = first = n
        return self._batch[n - first]

    def timing(self) -> dict[str, dict[str, float]]:
        """Per stream: messages, missed samples (none: the twin never drops), latency (simulated: 0 or more)."""
        return self._timing.summary()


class SimVideoSource(VideoSource):
    """The twin's stereo endoscope video (rendered on demand, ``rate_hz`` frames per second)."""

    def __init__(
        self, twin: DVRKTwin, clock: Clock | None = None, rate_hz: float = 30.0, renderer: object | None = None
    ) -> None:
        self.twin = twin
        self._clock = clock or ManualClock(twin.epoch_ns)
        self.rate_hz = float(rate_hz)
        self._renderer = renderer
        self._index = 0
        #: live clock only: frames that came while nobody read (never rendered)
        self.skipped = 0
        self._cams = twin.endoscope.stereo()

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def cameras(self) -> tuple:
        return (self._cams.left, self._cams.right)

    def _render(self):  # type: ignore[no-untyped-def]
        if self._renderer is None:
            from dvstear.sim.render import EndoscopeRenderer

            self._renderer = EndoscopeRenderer(self.twin)
        return self._renderer

    def start(self) -> None:
        self._render()
        now = self._clock.now_ns()
        period = 1e9 / self.rate_hz
        self._index = max(0, int(-(-(now - self.twin.epoch_ns) // period)))

    def frame_at(self, stamp_ns: int, index: int = 0) -> StereoFrame:
        """The stereo pair stamped ``stamp_ns``: the scene as it was ``capture_ns(stamp)`` (the video's latency)."""
        left, right = self._render().render(self.twin.capture_ns(stamp_ns), index)
        # the renderer returns new images every frame: the consumer owns them
        return StereoFrame(stamp_ns, left, right, self._cams.left, self._cams.right, index, owned=True)

    def read(self, timeout_s: float = 0.5) -> StereoFrame | None:
        if self._clock.live:
            # a live camera behind a reader that fell behind: the newest frame, as a ROS image
            # subscription (queue of one) hands it over; the frames in between are never rendered
            due = int((self._clock.now_ns() - self.twin.epoch_ns) * self.rate_hz // 1_000_000_000)
            if due > self._index:
                self.skipped += due - self._index
                self._index = due
        stamp = self.twin.epoch_ns + round(self._index * 1e9 / self.rate_hz)
        if not self._clock.wait_until(stamp, timeout_s):
            return None
        frame = self.frame_at(stamp, self._index)
        self._index += 1
        return frame

    def drop_until(self, stamp_ns: int) -> None:
        # frames not read are never rendered
        period = 1e9 / self.rate_hz
        self._index = max(self._index, int(-(-(stamp_ns - self.twin.epoch_ns) // period)))

    def stop(self) -> None:
        if self._renderer is not None:
            self._renderer.release()  # type: ignore[attr-defined]
            self._renderer = None
