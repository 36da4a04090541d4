"""The playback loop: video frames in, ghosts composited at each frame's stamp, frames out.

For each stereo frame: robot messages up to the frame's stamp are read; the ECM pose at the
frame's stamp is interpolated from the measured ECM poses around it (:class:`EcmTrack`); the
recording time comes from the :class:`PlaybackClock`; the compositor draws; every output gets the
pair. A frame whose ECM pose is unknown or stale is passed on without ghosts, and counted.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dvstear.geometry.interpolation import interpolate_pose
from dvstear.playback.clock import PlaybackClock
from dvstear.playback.compositor import Compositor
from dvstear.playback.outputs import FrameOutput
from dvstear.sources.base import ArmState, RobotSource, StereoFrame, VideoSource

Array = NDArray[np.float64]

__all__ = ["EcmTrack", "Player", "PlayerStats"]

log = logging.getLogger(__name__)


class EcmTrack:
    """Recent valid ``/ECM/measured_cp`` samples; the pose at any stamp among them (SLERP + linear)."""

    def __init__(self, max_age_ns: int = 200_000_000, keep: int = 256) -> None:
        self.max_age_ns = int(max_age_ns)
        self._samples: deque[tuple[int, Array]] = deque(maxlen=keep)

    def add(self, state: ArmState) -> None:
        if state.arm != "ECM" or not state.valid or state.measured_cp is None:
            return
        if self._samples and state.stamp_ns <= self._samples[-1][0]:
            return  # out of order or repeated: keep the track monotonic
        self._samples.append((int(state.stamp_ns), np.asarray(state.measured_cp, dtype=np.float64)))

    @property
    def last_stamp_ns(self) -> int:
        return self._samples[-1][0] if self._samples else -1

    def at(self, stamp_ns: int) -> Array | None:
        """``cart_T_ecm`` at ``stamp_ns``; None when there is no sample within ``max_age_ns`` of it."""
        s = self._samples
        if not s:
            return None
        if stamp_ns >= s[-1][0]:
            return s[-1][1] if stamp_ns - s[-1][0] <= self.max_age_ns else None
        if stamp_ns <= s[0][0]:
            return s[0][1] if s[0][0] - stamp_ns <= self.max_age_ns else None
        stamps = [t for t, _ in s]
        i = int(np.searchsorted(stamps, stamp_ns))
        (t0, a), (t1, b) = s[i - 1], s[i]
        if t1 - t0 > 2 * self.max_age_ns:
            return None
        return interpolate_pose(a, b, (stamp_ns - t0) / (t1 - t0))


@dataclass
class PlayerStats:
    frames: int = 0
    composited: int = 0
    without_ecm: int = 0
    #: live video only: older frames skipped for a newer one already waiting (the console shows the latest)
    dropped: int = 0
    compose_s: list[float] = field(default_factory=list)
    added_s: list[float] = field(default_factory=list)  # frame read -> handed to every output
    age_s: list[float] = field(default_factory=list)  # frame stamp -> handed to every output (source clock)
    video_stopped: bool = False

    def summary(self) -> dict[str, float]:
        c = np.array(self.compose_s) * 1e3 if self.compose_s else np.zeros(1)
        return {
            "frames": self.frames,
            "composited": self.composited,
            "frames_without_ecm_pose": self.without_ecm,
            "frames_dropped": self.dropped,
            "video_stopped": self.video_stopped,
            "compose_ms_median": float(np.median(c)),
            "compose_ms_p99": float(np.percentile(c, 99)),
            "added_latency_ms_median": float(np.median(self.added_s) * 1e3) if self.added_s else float("nan"),
            "added_latency_ms_p99": float(np.percentile(self.added_s, 99) * 1e3) if self.added_s else float("nan"),
            "frame_age_ms_median": float(np.median(self.age_s) * 1e3) if self.age_s else float("nan"),
        }


class Player:
    """Plays ``compositor``'s recording over ``video`` at ``clock``'s pace into ``outputs``."""

    def __init__(
        self,
        video: VideoSource,
        robot: RobotSource,
        compositor: Compositor,
        clock: PlaybackClock,
        outputs: list[FrameOutput],
        on_frame: Callable[[StereoFrame, int, tuple[NDArray[np.uint8], NDArray[np.uint8]]], None] | None = None,
        video_latency_ns: int = 0,
        on_raw: Callable[[StereoFrame, int], None] | None = None,
    ) -> None:
        """``on_frame(frame, rec_ns, shown)``: after the ghosts are drawn, before the outputs (it
        may draw more); ``on_raw(frame, index)``: before anything is drawn on the frame (the
        compositor draws in place on frames the source no longer needs: copy what you keep)."""
        self.video, self.robot, self.compositor, self.clock = video, robot, compositor, clock
        #: how much later a frame is stamped than what it shows (the rig's temporal calibration):
        #: eq. 3 takes the ECM pose of the moment the image was taken
        self.video_latency_ns = int(video_latency_ns)
        self.outputs = outputs
        self.on_frame = on_frame
        self.on_raw = on_raw
        self.ecm = EcmTrack()
        #: called with every robot sample read (after the ECM track has it): live follow scoring
        self.arm_observers: list[Callable[[ArmState], None]] = []
        self.stats = PlayerStats()
        self.stop_requested = False
        self.last_stamp_ns = 0

    def _pump_robot(self, until_ns: int, wait_s: float = 0.03) -> None:
        """Take robot messages until one ECM sample at or after the frame (to interpolate), or ``wait_s``."""
        deadline = time.monotonic() + wait_s
        while True:
            msgs = self.robot.read(timeout_s=0.012)
            for m in msgs:
                if isinstance(m, ArmState):
                    self.ecm.add(m)
                    for observe in self.arm_observers:
                        observe(m)
            if self.ecm.last_stamp_ns >= until_ns or time.monotonic() > deadline:
                return

    def step(self, timeout_s: float = 1.0) -> bool:
        """Process one frame; False when no frame came within ``timeout_s``."""
        frame = self.video.read(timeout_s=timeout_s)
        if frame is None:
            return False
        if self.video.clock.live:
            # live video queued while we were busy (the registration, a slow frame): the latest
            # one only, as a console shows it; the rest are stale and would only add latency
            while (newer := self.video.read(timeout_s=0.0)) is not None:
                frame = newer
                self.stats.dropped += 1
        self.process(frame)
        return True

    def process(self, frame: StereoFrame) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """One frame read by the caller (the operator app reads the video itself): ghosts drawn,
        every output written; returns the pair as shown."""
        t_read = time.perf_counter()
        self._pump_robot(frame.stamp_ns)
        self.last_stamp_ns = frame.stamp_ns
        self.stats.frames += 1
        if self.on_raw is not None:
            self.on_raw(frame, self.stats.frames - 1)
        rec_ns = self.clock.position(frame.stamp_ns)
        cart_T_ecm = self.ecm.at(frame.stamp_ns - self.video_latency_ns)
        if cart_T_ecm is None:
            self.stats.without_ecm += 1
            # shown as it came; a copy where the source still needs its images (or lent them
            # read-only): the frame hook and the outputs may draw on what is shown
            out = (frame.left, frame.right) if frame.owned else (frame.left.copy(), frame.right.copy())
        else:
            t0 = time.perf_counter()
            if self.compositor.tracker is not None:  # the markers, read before anything is drawn
                self.compositor.tracker.update(frame.left, frame.right, cart_T_ecm)
            # on the source's own images when it no longer needs them (no copy per eye)
            out = self.compositor.composite(frame.left, frame.right, cart_T_ecm, rec_ns, in_place=frame.owned)
            self.stats.compose_s.append(time.perf_counter() - t0)
            self.stats.composited += 1
        if self.on_frame is not None:  # may draw more (the live validation overlay) before the outputs
            self.on_frame(frame, rec_ns, out)
        for o in self.outputs:
            o.write(frame.stamp_ns, out[0], out[1])
        self.stats.added_s.append(time.perf_counter() - t_read)
        self.stats.age_s.append((self.video.clock.now_ns() - frame.stamp_ns) * 1e-9)
        return out

    def run(
        self,
        max_frames: int | None = None,
        max_video_s: float | None = None,
        progress: Callable[[int, int], None] | None = None,
        idle_timeout_s: float = 10.0,
    ) -> PlayerStats:
        """Until the (non-looping) recording ends, ``max_frames``, :attr:`stop_requested`, or no video
        frame for ``idle_timeout_s`` (the camera stopped: ``stats.video_stopped`` is set).
        ``max_video_s``: stop once that much video time has passed since the first frame (a live
        camera's dropped frames count: they were due)."""
        n = 0
        first_ns: int | None = None
        last_frame = time.monotonic()
        while not self.stop_requested and (max_frames is None or n < max_frames):
            if not self.step():
                if self.video.exhausted:
                    break  # the end of a recorded video
                if time.monotonic() - last_frame > idle_timeout_s:
                    log.warning("no video frame for %.0f s: playback stops", idle_timeout_s)
                    self.stats.video_stopped = True
                    break
                continue
            last_frame = time.monotonic()
            n += 1
            if first_ns is None:
                first_ns = self.last_stamp_ns
            if max_video_s is not None and self.last_stamp_ns - first_ns >= max_video_s * 1e9 - 1:
                break
            if progress is not None:
                progress(n, max_frames or 0)
            if self.clock.finished(self.last_stamp_ns):
                break
        return self.stats

    def close(self) -> None:
        for o in self.outputs:
            o.close()
