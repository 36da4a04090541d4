"""The operator app under pytest-qt, on Qt's offscreen platform (no display needed)."""

from __future__ import annotations

import os

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")  # before Qt is imported by pytest-qt's fixtures

import pytest


@pytest.fixture
def make_app(qtbot):
    """A started :class:`~dvstear.app.engine.Engine` on the twin and its :class:`MainWindow` (closed at the end)."""
    from dvstear.app.engine import Engine
    from dvstear.app.window import MainWindow
    from dvstear.backends import SourceConfig

    made = []

    def make(rig=None, oracle=False, study=None, recordings=None, realtime=False, video_fps=15.0, **twin_overrides):
        cfg = SourceConfig(resolution=(640, 360), video_fps=video_fps, realtime=realtime, twin_overrides=twin_overrides)
        engine = Engine("sim", cfg, rig=rig, oracle=oracle, study=study)
        win = MainWindow(engine, rig=None if rig is None else rig.path, recordings=recordings, study=study)
        qtbot.addWidget(win)
        win.show()
        engine.start()
        assert engine.wait_open(120), engine.open_error
        made.append(win)
        return win, engine

    yield make
    for win in made:
        if not win.closing:
            win.close()


def wait_status(qtbot, win, pred, timeout_s=120.0):
    """Wait (a liveness bound, not a rate) until ``pred(status)`` holds for the window's latest status."""
    qtbot.waitUntil(lambda: win.last_status is not None and bool(pred(win.last_status)), timeout=int(timeout_s * 1000))
    return win.last_status
