"""A recording as a source: its raw robot data (and its video, where it has video) replayed.

What a dvstear recording holds of the console (``/PSMx/measured_cp``, ``measured_js``,
``jaw/measured_js``, ``/ECM/...``, the pedals) comes back as the same :class:`ArmState` and
:class:`ButtonEvent` messages a live source gives, with the stamps they were recorded with, so
playback, calibration checks, the UI and tests run from files exactly as from a robot.

Pacing: with ``speed=None`` (the default) a :class:`ManualClock` starts at the first stamp and
every read moves it on to the next sample: as fast as the consumer reads, deterministic. With
``speed=1.0`` the data come in real time (``2.0`` twice as fast...), on a :class:`ReplayClock`
that runs on the recording's own time axis. Gaps in the recording are silences here, as they were
on the robot; the recording's ``/dvstear/gaps`` are kept in :attr:`RecordingRobotSource.gaps`.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from dvstear.camera.model import CameraModel
from dvstear.recording.reader import Recording, decode_image, read_recording
from dvstear.sources.base import (
    BUTTONS,
    ArmState,
    ButtonEvent,
    Clock,
    ManualClock,
    RobotMessage,
    RobotSource,
    SourceError,
    StereoFrame,
    StreamTiming,
    VideoSource,
)
from dvstear.sources.contract import camera_from_info

__all__ = ["RecordingRobotSource", "RecordingVideoSource", "ReplayClock", "open_recording"]


@dataclass
class ReplayClock(Clock):
    """The recording's time axis run at ``speed`` times real time from ``start_ns`` (integer ns)."""

    start_ns: int
    speed: float = 1.0
    _t0: float = field(default_factory=time.monotonic, repr=False)

    def now_ns(self) -> int:
        return self.start_ns + int((time.monotonic() - self._t0) * 1e9 * self.speed)

    def restart(self) -> None:
        self._t0 = time.monotonic()

    def sleep_until(self, stamp_ns: int) -> None:
        delay = (stamp_ns - self.now_ns()) * 1e-9 / self.speed
        if delay > 0:
            time.sleep(delay)


def open_recording(path: str | os.PathLike[str] | Recording) -> Recording:
    return path if isinstance(path, Recording) else read_recording(path)


def _arm_messages(rec: Recording, arm: str) -> list[ArmState]:
    """The recorded samples of ``arm``: pose joined with the joints (and jaw) of the same stamp."""
    cp, js, jaw = f"/{arm}/measured_cp", f"/{arm}/measured_js", f"/{arm}/jaw/measured_js"
    if cp not in rec.poses or js not in rec.joints:
        return []
    st_cp, st_js = rec.stamps[cp], rec.stamps[js]
    names = tuple(rec.joint_names.get(js, ()))
    idx = np.searchsorted(st_js, st_cp)
    jaw_st = rec.stamps.get(jaw)
    out = []
    for i, stamp in enumerate(st_cp):
        k = int(idx[i])
        if k >= len(st_js) or st_js[k] != stamp:
            continue  # a pose without its joint state (a damaged stretch): not a sample
        jaw_value = None
        if jaw_st is not None and len(jaw_st):
            j = int(np.searchsorted(jaw_st, stamp))
            if j < len(jaw_st) and jaw_st[j] == stamp:
                jaw_value = float(rec.joints[jaw][j, 0])
        out.append(ArmState(arm, int(stamp), rec.poses[cp][i], names, rec.joints[js][k], jaw_value))
    return out


class RecordingRobotSource(RobotSource):
    """The console data of a recording, replayed in stamp order (100 Hz, as recorded).

    Parameters
    ----------
    recording:
        a path (bag folder or ``.mcap``) or a :class:`Recording` already read.
    speed:
        None: as fast as it is read (a manual clock, deterministic); otherwise the replay rate
        relative to real time (1.0 real time).
    clock:
        a clock to share with a :class:`RecordingVideoSource` (made from ``speed`` otherwise).
    """

    def __init__(
        self,
        recording: str | os.PathLike[str] | Recording,
        speed: float | None = None,
        clock: Clock | None = None,
    ) -> None:
        super().__init__()
        self.recording = open_recording(recording)
        rec = self.recording
        if speed is not None and not (speed > 0):
            raise SourceError(f"replay speed must be positive, got {speed}")
        self.arms = tuple(a for a in ("ECM", *rec.metadata.get("psms", ()), "PSM1", "PSM2", "PSM3") if _has(rec, a))
        self.arms = tuple(dict.fromkeys(self.arms))
        if "ECM" not in self.arms:
            raise SourceError(f"{rec.path}: no /ECM/measured_cp in this recording: nothing to replay")
        msgs: list[RobotMessage] = []
        for arm in self.arms:
            msgs.extend(_arm_messages(rec, arm))
        for b in BUTTONS:
            topic = f"/console/{b}"
            for stamp, v in zip(rec.stamps.get(topic, ()), rec.values.get(topic, ()), strict=True):
                msgs.append(ButtonEvent(b, int(stamp), int(v)))
        msgs.sort(key=lambda m: m.stamp_ns)
        self._msgs = msgs
        self._stamps = np.array([m.stamp_ns for m in msgs], dtype=np.int64)
        self.start_ns = int(self._stamps[0]) if len(msgs) else 0
        self.end_ns = int(self._stamps[-1]) if len(msgs) else 0
        self.gaps = list(rec.gaps)
        self.truncated = rec.truncated
        self._clock = clock or (ManualClock(self.start_ns) if speed is None else ReplayClock(self.start_ns, speed))
        self._next = 0
        self._started = False
        self._timing = StreamTiming()
        self.period_ns = 10_000_000

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def finished(self) -> bool:
        """Every message has been read."""
        return self._next >= len(self._msgs)

    def start(self) -> None:
        if self._started:
            return
        if isinstance(self._clock, ReplayClock):
            self._clock.restart()
        self._next = int(np.searchsorted(self._stamps, self._clock.now_ns(), side="left"))
        self._started = True

    def stop(self) -> None:
        self._started = False

    def _read(self, timeout_s: float) -> list[RobotMessage]:
        if not self._started:
            raise SourceError("the recording source is not started (use start() or a with block)")
        if self.finished:
            self._clock.sleep_until(self._clock.now_ns() + int(timeout_s * 1e9))
            return []
        if not self._clock.wait_until(int(self._stamps[self._next]), timeout_s):
            return []
        now = self._clock.now_ns()
        end = int(np.searchsorted(self._stamps, now, side="right"))
        out = self._msgs[self._next : end]
        self._next = end
        arrival = self._clock.now_ns()
        for m in out:
            stream = f"/{m.arm}/measured_cp" if isinstance(m, ArmState) else f"/console/{m.button}"
            self._timing.note(stream, m.stamp_ns, arrival, self.period_ns if isinstance(m, ArmState) else None)
        return out

    def timing(self) -> dict[str, dict[str, float]]:
        return self._timing.summary()


def _has(rec: Recording, arm: str) -> bool:
    return f"/{arm}/measured_cp" in rec.poses and len(rec.stamps[f"/{arm}/measured_cp"]) > 0


class RecordingVideoSource(VideoSource):
    """The stereo video of a recording made with video (``record --video``, or a bag of the dVRK's cameras).

    Frames come at their recorded stamps on ``clock`` (share the robot source's clock to keep them
    in step with the kinematics). Left and right are paired by stamp.
    """

    def __init__(
        self,
        recording: str | os.PathLike[str] | Recording,
        clock: Clock | None = None,
        rig: str | None = None,
    ) -> None:
        self.recording = rec = open_recording(recording)
        rigs = sorted({t.split("/")[1] for t in rec.images if t.endswith(("/image_raw", "/image_raw/compressed"))})
        if rig is None and len(rigs) == 1:
            rig = rigs[0]
        if rig is None or rig not in rigs:
            raise SourceError(
                f"{rec.path}: no stereo video in this recording"
                + (
                    f" for rig {rig!r} (it has {rigs})"
                    if rigs and rig
                    else " (record it with `dvstear record --video`)"
                )
            )
        self.rig = rig
        topics = {}
        for eye in ("left", "right"):
            for suffix in ("image_raw/compressed", "image_raw"):
                if f"/{rig}/{eye}/{suffix}" in rec.images:
                    topics[eye] = f"/{rig}/{eye}/{suffix}"
                    break
        if len(topics) < 2:
            raise SourceError(f"{rec.path}: the video of {rig} lacks an eye (has {sorted(topics)})")
        self._topics = topics
        infos = {eye: rec.camera_infos.get(f"/{rig}/{eye}/camera_info") for eye in ("left", "right")}
        if infos["left"] is None or infos["right"] is None:
            raise SourceError(f"{rec.path}: no /{rig}/{{left,right}}/camera_info with the video")
        self._cams = (camera_from_info(infos["left"], "left"), camera_from_info(infos["right"], "right"))
        left_stamps = np.array([s for s, _ in rec.images[topics["left"]]], dtype=np.int64)
        right_stamps = np.array([s for s, _ in rec.images[topics["right"]]], dtype=np.int64)
        common, li, ri = np.intersect1d(left_stamps, right_stamps, return_indices=True)
        self._pairs = list(zip(common.tolist(), li.tolist(), ri.tolist(), strict=True))
        self.dropped = max(len(left_stamps), len(right_stamps)) - len(self._pairs)  # an eye without its pair
        self._clock = clock or ManualClock(int(common[0]) if len(common) else 0)
        self._next = 0
        self._lock = threading.Lock()

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def cameras(self) -> tuple[CameraModel, CameraModel]:
        return self._cams

    @property
    def stamps_ns(self) -> list[int]:
        return [s for s, _, _ in self._pairs]

    @property
    def exhausted(self) -> bool:
        return self._next >= len(self._pairs)

    def start(self) -> None:
        now = self._clock.now_ns()
        self._next = next((i for i, (s, _, _) in enumerate(self._pairs) if s >= now), len(self._pairs))

    def read(self, timeout_s: float = 0.5) -> StereoFrame | None:
        with self._lock:
            if self._next >= len(self._pairs):
                self._clock.sleep_until(self._clock.now_ns() + int(timeout_s * 1e9))
                return None
            stamp, li, ri = self._pairs[self._next]
            if not self._clock.wait_until(stamp, timeout_s):
                return None
            index = self._next
            self._next += 1
        rec = self.recording
        left = decode_image(rec, self._topics["left"], li)
        right = decode_image(rec, self._topics["right"], ri)
        return StereoFrame(stamp, left, right, self._cams[0], self._cams[1], index, owned=True)  # decoded anew

    def drop_until(self, stamp_ns: int) -> None:
        with self._lock:
            while self._next < len(self._pairs) and self._pairs[self._next][0] < stamp_ns:
                self._next += 1

    def stop(self) -> None:
        pass
