"""Playback clock: speed, pause, seek, step, loop, segment jumps (integer nanoseconds)."""

from __future__ import annotations

import pytest

from dvstear.errors import DvstearError
from dvstear.playback.clock import PlaybackClock

S = 1_000_000_000


def test_speeds_and_pause():
    for speed in (0.25, 0.5, 1.0, 1.7, 2.0):
        c = PlaybackClock(10 * S, 70 * S, speed=speed)
        assert c.position(5 * S) == 10 * S  # anchored on the first frame
        assert c.position(9 * S) == 10 * S + round(4 * S * speed)
    c = PlaybackClock(0, 60 * S)
    c.position(0)
    c.pause(10 * S)
    assert c.position(30 * S) == 10 * S
    c.resume(30 * S)
    assert c.position(35 * S) == 15 * S
    c.set_speed(0.5, 35 * S)
    assert c.position(45 * S) == 20 * S  # continuous through a speed change
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(DvstearError, match="speed"):
            c.set_speed(bad, 0)


def test_end_loop_seek_step():
    c = PlaybackClock(0, 10 * S)
    c.position(0)
    assert c.position(25 * S) == 10 * S and c.finished(25 * S)
    loop = PlaybackClock(0, 10 * S, loop=True)
    loop.position(0)
    assert loop.position(25 * S) == 5 * S and not loop.finished(25 * S)
    c.seek(4 * S, 30 * S)
    assert c.position(31 * S) == 5 * S
    c.seek(-5 * S, 31 * S)
    assert c.position(31 * S) == 0  # clamped
    c.step(33_000_000, 40 * S)  # played 9 s since the seek, then a frame forward, paused
    assert c.paused and c.position(50 * S) == 9 * S + 33_000_000
    c.step(-10 * S, 50 * S)
    assert c.position(50 * S) == 0
    c.seek_fraction(0.5, 50 * S)
    assert c.position(50 * S) == 5 * S
    c.cue(7 * S)
    assert c.position(100 * S) == 7 * S  # re-anchored on the next frame


def test_segment_jumps():
    segs = (("start", 1 * S), ("half_way", 20 * S), ("end", 40 * S))
    c = PlaybackClock(0, 45 * S, segments=segs)
    c.position(0)
    assert c.next_segment(0) == "start" and c.position(0) == 1 * S
    assert c.next_segment(0) == "half_way" and c.position(0) == 20 * S
    assert c.previous_segment(0) == "start"  # within a second of half_way: the one before
    c.seek(30 * S, 0)
    assert c.previous_segment(0) == "half_way" and c.position(0) == 20 * S
    c.seek(44 * S, 0)
    assert c.next_segment(0) is None and c.position(0) == 44 * S
    with pytest.raises(DvstearError):
        PlaybackClock(5, 5)
