"""Playback controls: each key or button action does to the playback clock what it says."""

from __future__ import annotations

import pytest

from dvstear.errors import DvstearError
from dvstear.playback.clock import PlaybackClock
from dvstear.playback.controls import ACTIONS, KEY_BINDINGS, SPEEDS, STEP_NS, PlaybackControls

S = 1_000_000_000


class _Player:
    last_stamp_ns = 0
    stop_requested = False


def _controls():
    clock = PlaybackClock(
        10 * S, 40 * S, speed=1.0, segments=(("start", 10 * S), ("half_way", 25 * S), ("end", 40 * S))
    )
    player = _Player()
    clock.position(0)  # anchors the recording's start at video time 0
    return clock, player, PlaybackControls(clock, player)


def test_every_bound_key_is_an_action():
    assert set(KEY_BINDINGS.values()) <= set(ACTIONS)


def test_pause_step_speed_segments_restart_quit():
    clock, player, c = _controls()
    player.last_stamp_ns = 2 * S
    assert clock.position(2 * S) == 12 * S
    c.apply("toggle_pause")
    player.last_stamp_ns = 5 * S
    assert clock.position(5 * S) == 12 * S  # paused: the recording stands still
    c.apply("step_forward")
    assert clock.position(5 * S) == 12 * S + STEP_NS
    c.apply("step_back")
    assert clock.position(5 * S) == 12 * S
    c.apply("toggle_pause")
    c.apply("faster")
    assert clock.speed == 1.25
    for _ in range(10):
        c.apply("faster")
    assert clock.speed == SPEEDS[-1]
    for _ in range(10):
        c.apply("slower")
    assert clock.speed == SPEEDS[0]
    c.apply("next_segment")
    assert clock.position(5 * S) == 25 * S
    c.apply("restart")
    assert clock.position(5 * S) == 10 * S
    assert c.key("q") and player.stop_requested
    assert not c.key("x")
    with pytest.raises(DvstearError, match="unknown playback action"):
        c.apply("fly")
