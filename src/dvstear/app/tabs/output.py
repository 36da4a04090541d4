"""The output screen: where the AR views go (windows, files, the ghost layer) and the rig's state."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

from PySide6 import QtGui, QtWidgets

from dvstear.app.tabs.base import Tab as _Tab
from dvstear.app.widgets import EyeWindow

if TYPE_CHECKING:
    from dvstear.app.window import MainWindow

log = logging.getLogger(__name__)

__all__ = ["OutputTab"]


class OutputTab(_Tab):
    """Where the composited eyes go besides this window: the console's monitors, ROS, the stereo display."""

    def __init__(self, win: MainWindow) -> None:
        super().__init__(win)
        from dvstear.playback.gst import gstreamer_support

        lay = QtWidgets.QFormLayout(self)
        screens = QtGui.QGuiApplication.screens()
        names = [
            f"{i}: {s.name() or 'screen'} {s.geometry().width()}x{s.geometry().height()}" for i, s in enumerate(screens)
        ]
        self.left_screen = QtWidgets.QComboBox()
        self.right_screen = QtWidgets.QComboBox()
        for combo, default in ((self.left_screen, 1), (self.right_screen, 2)):
            combo.addItems(names)
            combo.setCurrentIndex(min(default, len(names) - 1))
        self.windows_on = QtWidgets.QCheckBox("left and right eyes full screen on these monitors")
        self.windows_on.toggled.connect(self._windows)
        lay.addRow("left eye on", self.left_screen)
        lay.addRow("right eye on", self.right_screen)
        lay.addRow("console monitors", self.windows_on)
        self.ros = QtWidgets.QCheckBox("publish /<rig>/{left,right}/image_ar for the dVRK's displays")
        self.ros.setEnabled(self.engine.kind in ("ros1", "ros2"))
        if not self.ros.isEnabled():
            self.ros.setToolTip("only with a ROS source")
        self.ros.toggled.connect(self._ros)
        lay.addRow("ROS images", self.ros)
        self.support = gstreamer_support()
        self.gst = QtWidgets.QCheckBox("ghost layer on the colour key to @dvrk:stereo_source:left_ar / right_ar")
        self.gst.setEnabled(self.support.ok)
        self.gst.toggled.connect(self._gst)
        gst_note = QtWidgets.QLabel(
            "GStreamer "
            + (".".join(map(str, self.support.version)) if self.support.version else "not found")
            + (": ready" if self.support.ok else f": {self.support.reason}")
        )
        gst_note.setWordWrap(True)
        lay.addRow("stereo display (AR mode)", self.gst)
        lay.addRow("", gst_note)
        self.eye_windows: list[EyeWindow] = []

    def _windows(self, on: bool) -> None:
        for w in self.eye_windows:
            w.close()
        self.eye_windows = []
        if not on:
            return
        screens = QtGui.QGuiApplication.screens()
        for eye, combo in ((0, self.left_screen), (1, self.right_screen)):
            s = screens[min(combo.currentIndex(), len(screens) - 1)]
            w = EyeWindow(eye, s)
            w.showFullScreen()
            self.eye_windows.append(w)
        self.win.activateWindow()  # the control window stays in front on the side monitor

    def show_frames(self, left: Any, right: Any) -> None:
        for w in self.eye_windows:
            w.set_image(left if w.eye == 0 else right)

    def _ros(self, on: bool) -> None:
        eng = self.engine

        def run() -> None:
            if on:
                assert eng.sources is not None
                out = eng.sources.ar_output()
                if out is None:
                    raise RuntimeError("this source has no AR image output")
                eng.outputs["ros"] = out
            elif "ros" in eng.outputs:
                eng.outputs.pop("ros").close()

        eng.call(run)

    def _gst(self, on: bool) -> None:
        eng = self.engine

        def run() -> None:
            from dvstear.app.engine import GhostLayerOutput
            from dvstear.playback.gst import GstArStreams

            if on:
                w, h = eng.video.cameras[0].size
                eng.outputs["stereo-display"] = GhostLayerOutput(
                    GstArStreams(w, h, getattr(eng.video, "rate_hz", 30.0))
                )
            elif "stereo-display" in eng.outputs:
                eng.outputs.pop("stereo-display").close()

        eng.call(run)


# --- the window ---------------------------------------------------------------------------------------
