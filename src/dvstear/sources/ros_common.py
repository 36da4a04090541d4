"""What the ROS 1 and ROS 2 backends share: assembling callbacks into the source interfaces.

The backends only subscribe and publish (:mod:`~dvstear.sources.ros1`, :mod:`~dvstear.sources.ros2`);
everything else lives here, once: joining ``measured_cp`` with the latest ``measured_js`` and jaw
sample, stamp conversion (:func:`~dvstear.sources.contract.stamp_ns`, once, on arrival), pairing left
and right images by stamp, and the timing statistics (latency from stamp to arrival, missed
samples at the nominal rate, dropped frames) that the recorder and the UI show.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict, deque
from typing import Any

import numpy as np

from dvstear.camera.model import CameraModel
from dvstear.sources.base import ArmState, ButtonEvent, Clock, RobotMessage, SourceError, StereoFrame
from dvstear.sources.contract import camera_from_info, image_to_rgb, pose_from_msg, stamp_ns

__all__ = ["RobotAssembler", "StereoAssembler", "WallClock"]


class WallClock(Clock):
    """ROS time on a live system (wall clock, integer ns): the clock of the ROS backends' stamps."""

    def now_ns(self) -> int:
        return time.time_ns()

    def sleep_until(self, stamp_ns: int) -> None:
        delay = (stamp_ns - time.time_ns()) * 1e-9
        if delay > 0:
            time.sleep(delay)


class _Timing:
    def __init__(self, keep: int = 2000) -> None:
        self.latency_ns: dict[str, deque[int]] = defaultdict(lambda: deque(maxlen=keep))
        self.count: dict[str, int] = defaultdict(int)
        self.missed: dict[str, int] = defaultdict(int)
        self.last_stamp: dict[str, int] = {}
        self.last_arrival_ns: dict[str, int] = {}

    def note(self, stream: str, stamp: int, arrival_ns: int, period_ns: int | None) -> None:
        self.count[stream] += 1
        self.last_arrival_ns[stream] = arrival_ns
        if stamp:
            self.latency_ns[stream].append(arrival_ns - stamp)
            prev = self.last_stamp.get(stream)
            if prev is not None and period_ns and stamp - prev > 1.5 * period_ns:
                self.missed[stream] += round((stamp - prev) / period_ns) - 1
            self.last_stamp[stream] = stamp

    def summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for stream, n in sorted(self.count.items()):
            lat = np.array(self.latency_ns[stream], dtype=np.float64) * 1e-6
            out[stream] = {
                "messages": n,
                "missed": self.missed[stream],
                "latency_ms_median": float(np.median(lat)) if lat.size else float("nan"),
                "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else float("nan"),
            }
        return out


class RobotAssembler:
    """Callbacks in, :class:`RobotMessage` lists out (thread-safe)."""

    def __init__(self, clock: Clock, rate_hz: float = 100.0) -> None:
        self.clock = clock
        self.period_ns = int(1e9 / rate_hz)
        self._cv = threading.Condition()
        self._queue: list[RobotMessage] = []
        self._js: dict[str, tuple[tuple[str, ...], np.ndarray]] = {}
        self._jaw: dict[str, float] = {}
        self.timing = _Timing()
        self.waiting_for_joints = 0

    def _push(self, msg: RobotMessage) -> None:
        with self._cv:
            self._queue.append(msg)
            self._cv.notify_all()

    def on_measured_cp(self, arm: str, msg: Any) -> None:
        stamp = stamp_ns(msg.header)
        self.timing.note(f"/{arm}/measured_cp", stamp, self.clock.now_ns(), self.period_ns)
        if arm not in self._js:
            self.waiting_for_joints += 1  # a pose before the arm's first joint state: not usable yet
            return
        pose = pose_from_msg(msg) if stamp else None
        names, q = self._js[arm]
        self._push(ArmState(arm, stamp if pose is not None else 0, pose, names, q, self._jaw.get(arm)))

    def on_measured_js(self, arm: str, msg: Any) -> None:
        stamp = stamp_ns(msg.header)
        self.timing.note(f"/{arm}/measured_js", stamp, self.clock.now_ns(), self.period_ns)
        if stamp:
            self._js[arm] = (tuple(msg.name), np.asarray(msg.position, dtype=np.float64))

    def on_jaw(self, arm: str, msg: Any) -> None:
        stamp = stamp_ns(msg.header)
        if stamp and len(msg.position):
            self._jaw[arm] = float(msg.position[0])

    def on_button(self, name: str, msg: Any) -> None:
        stamp = stamp_ns(msg.header) or self.clock.now_ns()
        state = int(msg.buttons[0]) if len(msg.buttons) else 0
        self._push(ButtonEvent(name, stamp, state))

    def drain(self, timeout_s: float) -> list[RobotMessage]:
        with self._cv:
            if not self._queue and timeout_s > 0:
                self._cv.wait(timeout_s)
            out, self._queue = self._queue, []
        out.sort(key=lambda m: m.stamp_ns)
        return out

    def stale(self, stream: str, max_age_ns: int) -> bool:
        last = self.timing.last_arrival_ns.get(stream)
        return last is None or self.clock.now_ns() - last > max_age_ns


class StereoAssembler:
    """Left and right images (and camera infos) paired by stamp into :class:`StereoFrame` objects."""

    def __init__(self, clock: Clock, tolerance_ns: int = 5_000_000, keep: int = 2) -> None:
        self.clock = clock
        self.tolerance_ns = tolerance_ns
        self._cv = threading.Condition()
        self._pending: dict[str, deque[tuple[int, Any]]] = {"left": deque(maxlen=8), "right": deque(maxlen=8)}
        self._frames: deque[StereoFrame] = deque()
        self._keep = keep
        self.cameras: dict[str, CameraModel] = {}
        self.dropped = 0
        self.index = 0
        self.timing = _Timing()

    def on_info(self, eye: str, msg: Any) -> None:
        if eye not in self.cameras:
            try:
                self.cameras[eye] = camera_from_info(msg, eye)
            except Exception:  # a malformed CameraInfo: keep waiting for a good one
                return

    def on_image(self, eye: str, msg: Any) -> None:
        stamp = stamp_ns(msg.header)
        self.timing.note(f"image/{eye}", stamp, self.clock.now_ns(), None)
        if not stamp:
            return
        other = "right" if eye == "left" else "left"
        with self._cv:
            match = None
            for item in self._pending[other]:
                if abs(item[0] - stamp) <= self.tolerance_ns:
                    match = item
                    break
            if match is None:
                self._pending[eye].append((stamp, msg))
                return
            self._pending[other].remove(match)
            # anything older than this pair will never be paired
            for side in ("left", "right"):
                while self._pending[side] and self._pending[side][0][0] < stamp - self.tolerance_ns:
                    self._pending[side].popleft()
                    self.dropped += 1
            pair = {eye: msg, other: match[1]}
            try:
                frame = self._frame(stamp, pair["left"], pair["right"])
            except SourceError:  # an undecodable image: count it, keep going
                frame = None
            if frame is None:
                self.dropped += 1
                return
            self._frames.append(frame)
            while len(self._frames) > self._keep:
                self._frames.popleft()  # the consumer is behind: keep the newest
                self.dropped += 1
            self._cv.notify_all()

    def _frame(self, stamp: int, left: Any, right: Any) -> StereoFrame | None:
        if "left" not in self.cameras or "right" not in self.cameras:
            return None  # images before their camera_info: not usable yet
        self.index += 1
        return StereoFrame(
            stamp, image_to_rgb(left), image_to_rgb(right), self.cameras["left"], self.cameras["right"], self.index
        )

    def wait_cameras(self, timeout_s: float, rig: str) -> tuple[CameraModel, CameraModel]:
        """(left, right) from the camera_info topics, waiting up to ``timeout_s`` for both."""
        deadline = time.monotonic() + timeout_s
        while len(self.cameras) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        if len(self.cameras) < 2:
            raise SourceError(f"no camera_info on /{rig}/left and /{rig}/right within {timeout_s} s")
        return self.cameras["left"], self.cameras["right"]

    def read(self, timeout_s: float) -> StereoFrame | None:
        with self._cv:
            if not self._frames and timeout_s > 0:
                self._cv.wait(timeout_s)
            return self._frames.popleft() if self._frames else None
