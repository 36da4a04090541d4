"""The novice's pace: which moment of the recording to show at each video frame.

Recording time advances with the video's own stamps multiplied by the speed (any positive value;
the UI offers 0.25x to 2x), so playback follows the camera and never drifts from it. Pause,
seek, step, loop and jumps between the recording's segments all act at a given video stamp and
keep the mapping continuous afterwards. All times are integer nanoseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dvstear.errors import DvstearError

__all__ = ["PlaybackClock"]


@dataclass
class PlaybackClock:
    """Maps video stamps to recording time over ``[start_ns, end_ns]``."""

    start_ns: int
    end_ns: int
    speed: float = 1.0
    loop: bool = False
    segments: tuple[tuple[str, int], ...] = ()

    def __post_init__(self) -> None:
        if self.end_ns <= self.start_ns:
            raise DvstearError("a playback range must have a positive duration")
        self._check_speed(self.speed)
        self.paused = False
        self._anchor_video: int | None = None
        self._anchor_rec = int(self.start_ns)

    @staticmethod
    def _check_speed(speed: float) -> None:
        if not (math.isfinite(speed) and speed > 0.0):
            raise DvstearError(f"playback speed must be a positive number, got {speed}")

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns

    def _wrap(self, t: int) -> int:
        if self.loop:
            return self.start_ns + (t - self.start_ns) % self.duration_ns
        return min(max(t, self.start_ns), self.end_ns)

    def position(self, video_ns: int) -> int:
        """Recording time to show at ``video_ns`` (the first call anchors the clock there)."""
        if self._anchor_video is None:
            self._anchor_video = int(video_ns)
        if self.paused:
            return self._wrap(self._anchor_rec)
        return self._wrap(self._anchor_rec + round((video_ns - self._anchor_video) * self.speed))

    def cue(self, rec_ns: int) -> None:
        """Before playing: start at ``rec_ns`` on the first frame (whatever its stamp)."""
        self._anchor_video = None
        self._anchor_rec = self._wrap(int(rec_ns))

    def finished(self, video_ns: int) -> bool:
        """True once a non-looping playback has reached the end."""
        return not self.loop and self.position(video_ns) >= self.end_ns

    def _reanchor(self, video_ns: int, rec_ns: int) -> None:
        self._anchor_video = int(video_ns)
        self._anchor_rec = int(rec_ns)

    def set_speed(self, speed: float, video_ns: int) -> None:
        self._check_speed(speed)
        self._reanchor(video_ns, self.position(video_ns))
        self.speed = float(speed)

    def pause(self, video_ns: int) -> None:
        if not self.paused:
            self._reanchor(video_ns, self.position(video_ns))
            self.paused = True

    def resume(self, video_ns: int) -> None:
        if self.paused:
            self.paused = False
            self._reanchor(video_ns, self._anchor_rec)

    def toggle_pause(self, video_ns: int) -> None:
        (self.resume if self.paused else self.pause)(video_ns)

    def seek(self, rec_ns: int, video_ns: int) -> None:
        """Show recording time ``rec_ns`` (clamped, or wrapped when looping) from ``video_ns`` on."""
        self._reanchor(video_ns, self._wrap(int(rec_ns)))

    def seek_fraction(self, fraction: float, video_ns: int) -> None:
        self.seek(self.start_ns + round(min(max(fraction, 0.0), 1.0) * self.duration_ns), video_ns)

    def step(self, delta_ns: int, video_ns: int) -> None:
        """Pause and move by ``delta_ns`` of recording time (a frame forward or back)."""
        self.pause(video_ns)
        self._anchor_rec = self._wrap(self._anchor_rec + int(delta_ns))

    def restart(self, video_ns: int) -> None:
        self.seek(self.start_ns, video_ns)

    def next_segment(self, video_ns: int) -> str | None:
        """Jump to the start of the next segment; None (and no jump) if there is none."""
        now = self.position(video_ns)
        for name, stamp in sorted(self.segments, key=lambda s: s[1]):
            if stamp > now + 1_000_000:
                self.seek(stamp, video_ns)
                return name
        return None

    def previous_segment(self, video_ns: int, grace_ns: int = 1_000_000_000) -> str | None:
        """Jump to the start of the current segment, or the one before if within ``grace_ns`` of it."""
        now = self.position(video_ns)
        earlier = [(n, s) for n, s in sorted(self.segments, key=lambda s: s[1]) if s <= now]
        if not earlier:
            self.restart(video_ns)
            return None
        name, stamp = earlier[-1]
        if now - stamp < grace_ns and len(earlier) > 1:
            name, stamp = earlier[-2]
        self.seek(stamp, video_ns)
        return name
