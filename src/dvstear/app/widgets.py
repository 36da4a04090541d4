"""Small Qt widgets of the operator app: the stereo view, the playback timeline, the UI latency probe."""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

__all__ = ["EyeWindow", "LatencyProbe", "StereoView", "Timeline", "qimage"]


def qimage(rgb: np.ndarray) -> QtGui.QImage:
    """An RGB uint8 image as a QImage sharing its memory (keep ``rgb`` alive while it is drawn)."""
    rgb = np.ascontiguousarray(rgb)
    h, w = rgb.shape[:2]
    return QtGui.QImage(rgb.data, w, h, rgb.strides[0], QtGui.QImage.Format.Format_RGB888)


class StereoView(QtWidgets.QWidget):
    """Both eyes side by side, each scaled to fit with its aspect ratio kept."""

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.setMinimumSize(640, 200)
        self.setSizePolicy(QtWidgets.QSizePolicy.Policy.Expanding, QtWidgets.QSizePolicy.Policy.Expanding)
        self._arrays: tuple[np.ndarray, np.ndarray] | None = None
        self._images: tuple[QtGui.QImage, QtGui.QImage] | None = None
        self.message = "waiting for the video"
        self.banner = ""  # drawn over the top (e.g. the oracle calibration's warning)

    def set_images(self, left: np.ndarray, right: np.ndarray) -> None:
        self._arrays = (left, right)
        self._images = (qimage(left), qimage(right))
        self.update()

    @property
    def arrays(self) -> tuple[np.ndarray, np.ndarray] | None:
        """What is on screen now (the composited eyes)."""
        return self._arrays

    def paintEvent(self, event: QtGui.QPaintEvent) -> None:
        p = QtGui.QPainter(self)
        p.fillRect(self.rect(), QtGui.QColor(12, 12, 14))
        W, H = self.width(), self.height()
        if self._images is None:
            p.setPen(QtGui.QColor(180, 180, 180))
            p.drawText(self.rect(), QtCore.Qt.AlignmentFlag.AlignCenter, self.message)
            p.end()
            return
        p.setRenderHint(QtGui.QPainter.RenderHint.SmoothPixmapTransform, True)
        gap = 6
        iw, ih = self._images[0].width(), self._images[0].height()
        scale = min((W - gap) / 2 / iw, H / ih)
        w, h = int(iw * scale), int(ih * scale)
        x0 = (W - 2 * w - gap) // 2
        y0 = (H - h) // 2
        font = p.font()
        font.setBold(True)
        p.setFont(font)
        for k, (img, label) in enumerate(zip(self._images, ("left", "right"), strict=True)):
            r = QtCore.QRect(x0 + k * (w + gap), y0, w, h)
            p.drawImage(r, img)
            p.setPen(QtGui.QColor(255, 255, 255, 200))
            p.drawText(
                r.adjusted(8, 6, 0, 0), QtCore.Qt.AlignmentFlag.AlignLeft | QtCore.Qt.AlignmentFlag.AlignTop, label
            )
        if self.banner:
            r = QtCore.QRect(0, 0, W, 24)
            p.fillRect(r, QtGui.QColor(120, 60, 0, 200))
            p.setPen(QtGui.QColor(255, 230, 180))
            p.drawText(r, QtCore.Qt.AlignmentFlag.AlignCenter, self.banner)
        p.end()


class Timeline(QtWidgets.QWidget):
    """The recording's time line: segments (ticks and names), gaps (red), the position; a click seeks."""

    seek = QtCore.Signal(float)

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.setMinimumHeight(44)
        self.setSizePolicy(QtWidgets.QSizePolicy.Policy.Expanding, QtWidgets.QSizePolicy.Policy.Fixed)
        self.fraction = 0.0
        self.segments: list[tuple[str, float]] = []
        self.gaps: list[tuple[float, float]] = []
        self.duration_s = 0.0
        self.setCursor(QtCore.Qt.CursorShape.PointingHandCursor)

    def set_state(self, fraction: float, segments: list, gaps: list, duration_s: float) -> None:
        self.fraction = float(np.clip(fraction, 0.0, 1.0))
        self.segments = [(str(n), float(f)) for n, f in segments]
        self.gaps = [(float(a), float(b)) for a, b in gaps]
        self.duration_s = float(duration_s)
        self.update()

    def _bar(self) -> QtCore.QRect:
        return QtCore.QRect(8, 18, self.width() - 16, 12)

    def mousePressEvent(self, event: QtGui.QMouseEvent) -> None:
        bar = self._bar()
        self.seek.emit(float(np.clip((event.position().x() - bar.left()) / max(1, bar.width()), 0.0, 1.0)))

    def paintEvent(self, event: QtGui.QPaintEvent) -> None:
        p = QtGui.QPainter(self)
        bar = self._bar()
        p.fillRect(bar, QtGui.QColor(60, 60, 66))
        x = lambda f: bar.left() + int(np.clip(f, 0, 1) * bar.width())  # noqa: E731
        p.fillRect(
            QtCore.QRect(bar.left(), bar.top(), x(self.fraction) - bar.left(), bar.height()), QtGui.QColor(70, 130, 200)
        )
        for a, b in self.gaps:
            p.fillRect(QtCore.QRect(x(a), bar.top(), max(2, x(b) - x(a)), bar.height()), QtGui.QColor(220, 50, 50))
        p.setPen(self.palette().color(QtGui.QPalette.ColorRole.WindowText))
        small = p.font()
        small.setPointSizeF(max(7.0, small.pointSizeF() - 1))
        p.setFont(small)
        for name, f in self.segments:
            xi = x(f)
            p.drawLine(xi, bar.top() - 4, xi, bar.bottom() + 4)
            p.drawText(QtCore.QPoint(min(xi + 2, self.width() - 60), bar.top() - 5), name)
        xp = x(self.fraction)
        p.setPen(QtGui.QPen(QtGui.QColor(255, 170, 0), 3))
        p.drawLine(xp, bar.top() - 3, xp, bar.bottom() + 3)
        p.setPen(self.palette().color(QtGui.QPalette.ColorRole.WindowText))
        p.drawText(QtCore.QPoint(bar.left(), bar.bottom() + 13), f"{self.fraction * self.duration_s:6.1f} s")
        p.drawText(QtCore.QPoint(bar.right() - 60, bar.bottom() + 13), f"{self.duration_s:6.1f} s")
        p.end()


class LatencyProbe(QtCore.QObject):
    """How late the UI's event loop runs: a precise timer every ``interval_ms``; its lateness (ms) kept."""

    def __init__(self, interval_ms: int = 20, keep: int = 3000, parent: QtCore.QObject | None = None) -> None:
        super().__init__(parent)
        self.interval_ms = interval_ms
        self.samples: deque[float] = deque(maxlen=keep)
        self._timer = QtCore.QTimer(self)
        self._timer.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
        self._timer.timeout.connect(self._tick)
        self._last: float | None = None

    def start(self) -> None:
        self._last = time.perf_counter()
        self._timer.start(self.interval_ms)

    def _tick(self) -> None:
        now = time.perf_counter()
        if self._last is not None:
            self.samples.append(max(0.0, (now - self._last) * 1e3 - self.interval_ms))
        self._last = now

    def reset(self) -> None:
        self.samples.clear()

    def summary(self) -> dict[str, Any]:
        a = np.array(self.samples) if self.samples else np.zeros(1)
        return {
            "samples": len(self.samples),
            "median_ms": float(np.median(a)),
            "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()),
        }


class EyeWindow(QtWidgets.QWidget):
    """One eye, full screen on one of the console's monitors."""

    def __init__(self, eye: int, screen: QtGui.QScreen | None = None) -> None:
        super().__init__(None, QtCore.Qt.WindowType.Window | QtCore.Qt.WindowType.FramelessWindowHint)
        self.eye = eye
        self.setWindowTitle(f"dvstear {('left', 'right')[eye]} eye")
        self._img: QtGui.QImage | None = None
        self._array: np.ndarray | None = None
        if screen is not None:
            self.setScreen(screen)
            self.setGeometry(screen.geometry())

    def set_image(self, rgb: np.ndarray) -> None:
        self._array = rgb
        self._img = qimage(rgb)
        self.update()

    def paintEvent(self, event: QtGui.QPaintEvent) -> None:
        p = QtGui.QPainter(self)
        p.fillRect(self.rect(), QtGui.QColor(0, 0, 0))
        if self._img is not None:
            p.drawImage(self.rect(), self._img)
        p.end()
