"""The base of the window's screens (the recording, playback, calibration, output and study tabs)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

from PySide6 import QtWidgets

from dvstear.app.engine import Activity, Engine, EngineEvent
from dvstear.app.status import EngineStatus

if TYPE_CHECKING:
    from dvstear.app.window import MainWindow

__all__ = ["Tab"]

A = TypeVar("A", bound=Activity)


class Tab(QtWidgets.QWidget):
    """A screen of the window: its engine, the activity calls it queues, the status and events it shows."""

    def __init__(self, win: MainWindow) -> None:
        super().__init__()
        self.win = win
        self.engine: Engine = win.engine

    def act(self, kind: type[A], call: Callable[[A], object]) -> None:
        """``call`` the engine's activity of ``kind`` (in its slot) on the engine thread; an error if
        the activity there is of another kind or none runs (the engine logs it)."""

        def run() -> None:
            a = self.engine.activities.get(kind.slot)
            if not isinstance(a, kind):
                raise RuntimeError(f"no {kind.__name__} is running in the {kind.slot} slot")
            call(a)

        self.engine.call(run)

    def update_status(self, status: EngineStatus) -> None:
        pass

    def on_event(self, event: EngineEvent) -> None:
        pass
