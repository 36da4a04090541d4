"""The base of the window's screens (the recording, playback, calibration, output and study tabs)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from PySide6 import QtWidgets

from dvstear.app.engine import Engine, EngineEvent

if TYPE_CHECKING:
    from dvstear.app.window import MainWindow

__all__ = ["Tab"]


class Tab(QtWidgets.QWidget):
    """A screen of the window: its engine, the activity calls it queues, the status and events it shows."""

    def __init__(self, win: MainWindow) -> None:
        super().__init__()
        self.win = win
        self.engine: Engine = win.engine

    def act(self, slot: str, method: str, *args: Any) -> None:
        """Call ``method`` of the engine's activity in ``slot`` (on the engine thread)."""

        def run() -> None:
            a = self.engine.activities.get(slot)
            if a is None:
                raise RuntimeError(f"no {slot} is running")
            getattr(a, method)(*args)

        self.engine.call(run)

    def update_status(self, status: dict[str, Any]) -> None:
        pass

    def on_event(self, event: EngineEvent) -> None:
        pass
