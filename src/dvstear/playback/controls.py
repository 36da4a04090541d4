"""Playback controls: what a key or a button does to the playback, in one place for the CLI's window and the UI.

Actions act on a :class:`~dvstear.playback.clock.PlaybackClock` at the video time of the frame on
screen (``Player.last_stamp_ns``), so a pause or a step takes effect at the frame the person sees.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dvstear.errors import DvstearError

if TYPE_CHECKING:
    from dvstear.playback.clock import PlaybackClock
    from dvstear.playback.player import Player

__all__ = ["ACTIONS", "KEY_BINDINGS", "SPEEDS", "STEP_NS", "PlaybackControls"]

#: The speeds ``faster`` and ``slower`` move through (the paper's 0.25x to 2x).
SPEEDS = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
#: One step forward or back: about one frame at 30 frames/s.
STEP_NS = 33_000_000

ACTIONS = (
    "toggle_pause",
    "step_forward",
    "step_back",
    "next_segment",
    "previous_segment",
    "faster",
    "slower",
    "restart",
    "quit",
)

#: Keys of the live window (``dvstear play --window``); the UI's buttons call the same actions.
KEY_BINDINGS = {
    " ": "toggle_pause",
    ".": "step_forward",
    ",": "step_back",
    "]": "next_segment",
    "[": "previous_segment",
    "+": "faster",
    "=": "faster",
    "-": "slower",
    "r": "restart",
    "q": "quit",
}


class PlaybackControls:
    """Applies actions to a playback clock (and asks a player to stop on ``quit``)."""

    def __init__(self, clock: PlaybackClock, player: Player | None = None) -> None:
        self.clock, self.player = clock, player

    @property
    def now_ns(self) -> int:
        return self.player.last_stamp_ns if self.player is not None else 0

    def apply(self, action: str) -> None:
        """Do ``action`` (one of :data:`ACTIONS`)."""
        c, now = self.clock, self.now_ns
        if action == "toggle_pause":
            c.toggle_pause(now)
        elif action == "step_forward":
            c.step(STEP_NS, now)
        elif action == "step_back":
            c.step(-STEP_NS, now)
        elif action == "next_segment":
            c.next_segment(now)
        elif action == "previous_segment":
            c.previous_segment(now)
        elif action == "faster":
            c.set_speed(min([s for s in SPEEDS if s > c.speed] or [SPEEDS[-1]]), now)
        elif action == "slower":
            c.set_speed(max([s for s in SPEEDS if s < c.speed] or [SPEEDS[0]]), now)
        elif action == "restart":
            c.restart(now)
        elif action == "quit":
            if self.player is not None:
                self.player.stop_requested = True
        else:
            raise DvstearError(f"unknown playback action {action!r} (known: {', '.join(ACTIONS)})")

    def key(self, key: str) -> bool:
        """Apply the action bound to ``key``; False for an unbound key."""
        action = KEY_BINDINGS.get(key)
        if action is None:
            return False
        self.apply(action)
        return True
