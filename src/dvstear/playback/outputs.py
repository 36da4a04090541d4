"""Where composited frames go: MP4 files (PyAV, H.264), in-process consumers, a live window.

Every output implements ``write(stamp_ns, left, right)`` and ``close()``; the player hands each
composited stereo pair to all of them. Frames are RGB uint8, rows top first.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from dvstear.errors import DvstearError

U8 = NDArray[np.uint8]

__all__ = ["CallbackOutput", "FrameOutput", "Mp4Writer", "StereoMp4Output", "WindowOutput", "side_by_side"]


class FrameOutput(Protocol):
    def write(self, stamp_ns: int, left: U8, right: U8) -> None: ...

    def close(self) -> None: ...


def side_by_side(left: U8, right: U8, out: U8 | None = None) -> U8:
    """Left and right next to each other (into ``out`` when given: no allocation)."""
    h, w = left.shape[:2]
    if out is None or out.shape != (h, 2 * w, 3):
        out = np.empty((h, 2 * w, 3), np.uint8)
    out[:, :w] = left
    out[:, w:] = right
    return out


class Mp4Writer:
    """One H.264 MP4 file (yuv420p, constant frame rate) written with PyAV (FFmpeg's own libraries)."""

    def __init__(self, path: str | os.PathLike[str], width: int, height: int, fps: float, crf: int = 18) -> None:
        import av

        if width % 2 or height % 2:
            raise DvstearError(f"H.264 needs even image sizes, got {width}x{height}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = Fraction(fps).limit_denominator(1001)
        try:
            self._container = av.open(str(self.path), mode="w")
        except OSError as exc:
            raise DvstearError(f"{self.path}: cannot create the video file ({exc})") from exc
        self._stream = self._container.add_stream("libx264", rate=self.fps)
        self._stream.width, self._stream.height = width, height
        self._stream.pix_fmt = "yuv420p"
        self._stream.options = {"crf": str(crf), "preset": "veryfast"}
        self.frames = 0
        self._av = av

    def write_frame(self, rgb: U8) -> None:
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        if self._container is None:
            return
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None  # type: ignore[assignment]


class StereoMp4Output:
    """``left.mp4``, ``right.mp4`` and ``side_by_side.mp4`` in a folder (any subset)."""

    def __init__(
        self,
        folder: str | os.PathLike[str],
        width: int,
        height: int,
        fps: float,
        eyes: tuple[str, ...] = ("left", "right", "side_by_side"),
        prefix: str = "",
    ) -> None:
        self.folder = Path(folder)
        self.writers: dict[str, Mp4Writer] = {}
        for eye in eyes:
            w = 2 * width if eye == "side_by_side" else width
            self.writers[eye] = Mp4Writer(self.folder / f"{prefix}{eye}.mp4", w, height, fps)
        self._sbs: U8 | None = None

    @property
    def paths(self) -> dict[str, Path]:
        return {k: w.path for k, w in self.writers.items()}

    def write(self, stamp_ns: int, left: U8, right: U8) -> None:
        if "left" in self.writers:
            self.writers["left"].write_frame(left)
        if "right" in self.writers:
            self.writers["right"].write_frame(right)
        if "side_by_side" in self.writers:
            self._sbs = side_by_side(left, right, self._sbs)
            self.writers["side_by_side"].write_frame(self._sbs)

    def close(self) -> None:
        for w in self.writers.values():
            w.close()


class CallbackOutput:
    """Hands each composited pair to a function (the UI, a ROS image publisher, a test)."""

    def __init__(self, fn: Callable[[int, U8, U8], Any]) -> None:
        self.fn = fn

    def write(self, stamp_ns: int, left: U8, right: U8) -> None:
        self.fn(stamp_ns, left, right)

    def close(self) -> None:
        pass


class WindowOutput:
    """A live window (side by side) where a display and OpenCV's GUI exist.

    The project installs OpenCV's headless build; for a window install ``opencv-python`` in the
    environment (same API). Keys: space pause, , and . step, [ and ] segments, - and + speed, q quit;
    ``on_key`` receives them.
    """

    def __init__(
        self, title: str = "dvstear", on_key: Callable[[str], object] | None = None, scale: float = 0.5
    ) -> None:
        import cv2

        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux"):
            raise DvstearError("no display (DISPLAY is not set): use --out to write videos instead")
        try:
            cv2.namedWindow(title, cv2.WINDOW_NORMAL)
        except cv2.error as exc:
            raise DvstearError(
                "this OpenCV has no GUI support (opencv-python-headless); "
                "`.venv/bin/pip install opencv-python` for a live window"
            ) from exc
        self.title, self.on_key, self.scale = title, on_key, scale
        self._cv2 = cv2
        self._sbs: U8 | None = None

    def write(self, stamp_ns: int, left: U8, right: U8) -> None:
        cv2 = self._cv2
        self._sbs = side_by_side(left, right, self._sbs)
        img = cv2.resize(self._sbs, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_AREA)
        cv2.imshow(self.title, cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        key = cv2.waitKey(1) & 0xFF
        if key != 0xFF and self.on_key is not None:
            self.on_key(chr(key))

    def close(self) -> None:
        self._cv2.destroyWindow(self.title)
