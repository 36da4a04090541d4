"""SIGINT and SIGTERM handled as a robot lab needs: whatever has a recording or a video open stops
cleanly and says what it saved; a second signal exits at once.

``timeout``, systemd and ``docker stop`` send SIGTERM, a person at the terminal Ctrl-C (SIGINT).
Python's default turns SIGINT into ``KeyboardInterrupt`` wherever the main thread happens to be
(possibly half way through writing a chunk) and SIGTERM into an exit that closes nothing.
:func:`stop_on_signals` instead calls ``request_stop`` (a loop's flag, checked between steps),
so the file is closed on a step boundary by the code that opened it. A second signal means "now":
the process exits with ``128 + signum`` without closing anything; the recording is still readable
up to its last flushed chunk (the writer flushes every half second of data).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType

__all__ = ["StopRequest", "stop_on_signals"]


class StopRequest:
    """Which signal asked for the stop (``None``: none did)."""

    def __init__(self) -> None:
        self.signal_name: str | None = None

    @property
    def requested(self) -> bool:
        return self.signal_name is not None


@contextmanager
def stop_on_signals(
    request_stop: Callable[[], None], say: Callable[[str], None] | None = None
) -> Iterator[StopRequest]:
    """While inside, SIGINT and SIGTERM call ``request_stop`` once; a second signal exits at once.

    Outside the main thread (where Python cannot install handlers) it does nothing.
    """
    state = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return
    tell = say or (lambda m: sys.stderr.write(m + "\n"))

    def handler(signum: int, _frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if state.requested:
            tell(f"{name} again: exiting now (the recording is readable up to its last flushed chunk)")
            os._exit(128 + signum)
        state.signal_name = name
        tell(f"{name}: stopping cleanly (again to exit at once)")
        request_stop()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield state
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
