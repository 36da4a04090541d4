"""Robot and video source interfaces, and the clocks they stamp with.

Data are what the dVRK console publishes (``../shared/reference/dvrk.md``):

- per PSM: ``/PSMx/measured_cp`` (``ecm_T_psm``: the tool in the ECM tip frame, with setup
  joints), ``/PSMx/measured_js`` (``yaw, pitch, insertion, roll, wrist_pitch, wrist_yaw``) and
  ``/PSMx/jaw/measured_js`` (the jaw opening angle, rad);
- the ECM: ``/ECM/measured_cp`` (``cart_T_ecm``) and ``/ECM/measured_js``;
- the console's ``clutch``, ``camera`` and ``operator_present`` buttons (0 released, 1 pressed, 2 tap).

All stamps are integer nanoseconds on one monotonic clock; a stamp of 0 means "no valid data"
(dVRK 2.4 publishes invalid data with stamp 0). Images are RGB ``uint8`` arrays (rows top first).
"""

from __future__ import annotations

import abc
import threading
import time
from collections import defaultdict, deque
from dataclasses import dataclass, field
from types import TracebackType
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.errors import DvstearError

Array = NDArray[np.float64]

__all__ = [
    "ArmState",
    "ButtonEvent",
    "Clock",
    "FrameSink",
    "ManualClock",
    "MonotonicClock",
    "RobotMessage",
    "RobotSource",
    "SourceError",
    "StereoFrame",
    "StreamTiming",
    "VideoSource",
]

BUTTONS = ("clutch", "camera", "operator_present")


class SourceError(DvstearError):
    """A robot or video source failed (not connected, stale, malformed data)."""


@dataclass(frozen=True)
class ArmState:
    """One sample of one arm, as the console publishes it.

    ``measured_cp`` is ``ecm_T_psm`` for a PSM and ``cart_T_ecm`` for the ECM (metres); ``jaw``
    is the PSM's jaw opening angle in radians (None for the ECM). ``stamp_ns == 0`` marks an
    invalid sample; such samples carry no pose.
    """

    arm: str
    stamp_ns: int
    measured_cp: Array | None
    joint_names: tuple[str, ...]
    joint_positions: Array
    jaw: float | None = None

    @property
    def valid(self) -> bool:
        return self.stamp_ns != 0 and self.measured_cp is not None


@dataclass(frozen=True)
class ButtonEvent:
    """A console button changed: ``clutch``, ``camera`` or ``operator_present``."""

    button: str
    stamp_ns: int
    state: int  # 0 released, 1 pressed, 2 quick tap

    @property
    def pressed(self) -> bool:
        return self.state != 0


RobotMessage = ArmState | ButtonEvent


@dataclass(frozen=True)
class StereoFrame:
    """A stereo pair captured at ``stamp_ns`` (RGB uint8, rows top first) and the cameras' intrinsics."""

    stamp_ns: int
    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    left_camera: CameraModel
    right_camera: CameraModel
    index: int = 0
    #: the source keeps no reference to the images: a consumer may draw on them (the player
    #: composites in place then, saving a copy of each eye per frame)
    owned: bool = False


class FrameSink(Protocol):
    """Where composited stereo frames go: MP4 files, a window, ROS image topics (RGB uint8)."""

    def write(self, stamp_ns: int, left: NDArray[np.uint8], right: NDArray[np.uint8]) -> None: ...

    def close(self) -> None: ...


class StreamTiming:
    """Per stream: messages, samples missed at the nominal rate, latency from stamp to arrival.

    One implementation for every source (the twin, ROS 1, ROS 2, recordings), so the recorder and
    the UI show the same figures whatever the backend.
    """

    def __init__(self, keep: int = 2000) -> None:
        self.latency_ns: dict[str, deque[int]] = defaultdict(lambda: deque(maxlen=keep))
        self.count: dict[str, int] = defaultdict(int)
        self.missed: dict[str, int] = defaultdict(int)
        self.last_stamp: dict[str, int] = {}
        self.last_arrival_ns: dict[str, int] = {}
        self._lock = threading.Lock()

    def note(self, stream: str, stamp: int, arrival_ns: int, period_ns: int | None) -> None:
        with self._lock:
            self.count[stream] += 1
            self.last_arrival_ns[stream] = arrival_ns
            if stamp:
                self.latency_ns[stream].append(arrival_ns - stamp)
                prev = self.last_stamp.get(stream)
                if prev is not None and period_ns and stamp - prev > 1.5 * period_ns:
                    self.missed[stream] += round((stamp - prev) / period_ns) - 1
                self.last_stamp[stream] = stamp

    def count_missed(self, stream: str, n: int = 1) -> None:
        """``n`` samples of ``stream`` that came but could not be used (too late to keep the order)."""
        with self._lock:
            self.missed[stream] += n

    def summary(self) -> dict[str, dict[str, float]]:
        out = {}
        with self._lock:
            for stream, n in sorted(self.count.items()):
                lat = np.array(self.latency_ns[stream], dtype=np.float64) * 1e-6
                out[stream] = {
                    "messages": n,
                    "missed": self.missed[stream],
                    "latency_ms_median": float(np.median(lat)) if lat.size else float("nan"),
                    "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else float("nan"),
                }
        return out


class Clock(abc.ABC):
    """The one monotonic clock a session stamps everything with (integer nanoseconds)."""

    #: time runs by itself (a robot, a camera): whoever falls behind must skip, not queue up
    live: bool = False

    @abc.abstractmethod
    def now_ns(self) -> int: ...

    @abc.abstractmethod
    def sleep_until(self, stamp_ns: int) -> None: ...

    def wait_until(self, stamp_ns: int, timeout_s: float) -> bool:
        """Sleep until ``stamp_ns`` if it comes within ``timeout_s`` (True), else sleep the timeout (False).

        What a source's ``read`` does while its next sample is due: real time on a live clock,
        simulated time moved on with a :class:`ManualClock`.
        """
        now = self.now_ns()
        if stamp_ns <= now:
            return True
        if stamp_ns - now > timeout_s * 1e9:
            self.sleep_until(now + int(timeout_s * 1e9))
            return False
        self.sleep_until(stamp_ns)
        return True


class MonotonicClock(Clock):
    """``time.monotonic_ns``: the live clock."""

    live = True

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, stamp_ns: int) -> None:
        delay = (stamp_ns - time.monotonic_ns()) * 1e-9
        if delay > 0:
            time.sleep(delay)


@dataclass
class ManualClock(Clock):
    """A clock that only moves when told to: deterministic simulation and tests."""

    stamp_ns: int = 1_000_000_000
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def now_ns(self) -> int:
        with self._lock:
            return self.stamp_ns

    def advance(self, delta_ns: int) -> int:
        with self._lock:
            self.stamp_ns += int(delta_ns)
            return self.stamp_ns

    def set(self, stamp_ns: int) -> None:
        with self._lock:
            if stamp_ns < self.stamp_ns:
                raise SourceError("a monotonic clock cannot go backwards")
            self.stamp_ns = int(stamp_ns)

    def sleep_until(self, stamp_ns: int) -> None:
        # Simulated time: sleeping means the time has come.
        with self._lock:
            self.stamp_ns = max(self.stamp_ns, int(stamp_ns))


class _Lifecycle:
    def start(self) -> None:
        """Connect / begin producing data."""

    def stop(self) -> None:
        """Disconnect; safe to call twice."""

    def __enter__(self):  # type: ignore[no-untyped-def]
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


class RobotSource(_Lifecycle, abc.ABC):
    """Time-stamped robot data in the console's form. Implementations: sim, ROS 1, ROS 2, files.

    ``read`` returns every message received since the previous call, in stamp order, waiting up
    to ``timeout_s`` for at least one; the latest state of each arm and button is kept for the UI.
    """

    #: Arm names this source provides (``"ECM"``, ``"PSM1"``, ``"PSM3"``...).
    arms: tuple[str, ...] = ()
    #: The arms' serial numbers, where the source knows them (the dVRK console's configuration,
    #: the twin's robot, a recording's metadata): a rig is checked against them. Empty: unknown.
    serials: dict[str, str] = {}  # noqa: RUF012 - replaced per instance by the factory, never mutated

    def __init__(self) -> None:
        self._latest: dict[str, ArmState] = {}
        self._buttons: dict[str, int] = dict.fromkeys(BUTTONS, 0)

    @property
    @abc.abstractmethod
    def clock(self) -> Clock:
        """The clock this source's stamps are on."""

    @abc.abstractmethod
    def _read(self, timeout_s: float) -> list[RobotMessage]: ...

    def read(self, timeout_s: float = 0.1) -> list[RobotMessage]:
        messages = self._read(timeout_s)
        for msg in messages:
            if isinstance(msg, ArmState):
                if msg.valid:
                    self._latest[msg.arm] = msg
            else:
                self._buttons[msg.button] = msg.state
        return messages

    @abc.abstractmethod
    def timing(self) -> dict[str, dict[str, float]]:
        """Per stream (``/PSM1/measured_cp``...): ``messages``, ``missed`` (samples missing at the
        nominal rate), ``latency_ms_median`` and ``latency_ms_p99`` (stamp to arrival)."""

    def latest(self, arm: str) -> ArmState | None:
        """The most recent valid sample of ``arm`` read so far (None before the first)."""
        return self._latest.get(arm)

    def button(self, name: str) -> int:
        """Current state of a console button (0 released, 1 pressed)."""
        return self._buttons[name]


class VideoSource(_Lifecycle, abc.ABC):
    """Time-stamped stereo frames with their intrinsics. Implementations: sim, ROS 1, ROS 2, files."""

    @property
    @abc.abstractmethod
    def clock(self) -> Clock: ...

    @property
    @abc.abstractmethod
    def cameras(self) -> tuple[CameraModel, CameraModel]:
        """(left, right) intrinsics of the frames this source produces."""

    @abc.abstractmethod
    def read(self, timeout_s: float = 0.5) -> StereoFrame | None:
        """The next frame, waiting up to ``timeout_s``; None when none came."""

    @property
    def exhausted(self) -> bool:
        """No frame will ever come again (the end of a file); live sources never are."""
        return False

    def drop_until(self, stamp_ns: int) -> None:
        """Discard frames stamped before ``stamp_ns`` (a collector that only needs the latest)."""
        while True:
            frame = self.read(timeout_s=0.0)
            if frame is None or frame.stamp_ns >= stamp_ns:
                return
