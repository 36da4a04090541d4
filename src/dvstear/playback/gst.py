"""The ghost layer as GStreamer streams for the dVRK's 2026 stereo display (``dvrk_console`` ``stereo_display``).

That display composites a left and a right AR stream over the endoscope video with
``glvideomixer`` and an optional colour key, configured as
``"ar": {"left": {"gst_input": "@dvrk:stereo_source:left_ar"}, "right": {...}, "color_key": [0, 255, 0]}``;
frames move between processes over GStreamer's ``unixfd`` sockets (``unixfdsink`` /
``unixfdsrc``, GStreamer 1.24 or newer). Here each eye's ghost layer, drawn alone on the colour-key
background, is piped as raw RGB into a ``gst-launch-1.0`` pipeline per eye::

    fdsrc ! rawvideoparse (RGB, WxH, fps) ! videoconvert ! <sink>

with ``unixfdsink socket-path=...`` as the sink by default. Debian 12 ships GStreamer 1.22, which
has no ``unixfdsink``: :func:`gstreamer_support` says so, and the output refuses with that reason
(any other sink, ``filesink`` in the tests, runs the same pipeline up to it). A subprocess per eye
rather than PyGObject: no compiled bindings in the virtual environment. A thread per eye writes
the newest frame into its pipe, so a stalled display never blocks the engine (a frame that finds
the previous one still waiting replaces it, counted in :attr:`GstArStreams.dropped`).
"""

from __future__ import annotations

import os
import queue
import re
import shutil
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dvstear.errors import DvstearError

U8 = NDArray[np.uint8]

__all__ = ["COLOR_KEY", "GstArStreams", "GstSupport", "gstreamer_support", "socket_path_for"]

#: The stereo display's default colour key (RGB): pixels of exactly this colour show the video.
COLOR_KEY = (0, 255, 0)
MIN_VERSION = (1, 24)


@dataclass(frozen=True)
class GstSupport:
    version: tuple[int, int, int] | None
    unixfdsink: bool
    reason: str  # empty when the AR streams can run

    @property
    def ok(self) -> bool:
        return not self.reason


def gstreamer_support() -> GstSupport:
    """Is there a GStreamer that can feed the stereo display (1.24+ with ``unixfdsink``)? Says why not."""
    launch, inspect = shutil.which("gst-launch-1.0"), shutil.which("gst-inspect-1.0")
    if launch is None or inspect is None:
        return GstSupport(None, False, "GStreamer's tools are not installed (apt install gstreamer1.0-tools)")
    try:
        out = subprocess.run([launch, "--version"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError) as exc:
        return GstSupport(None, False, f"gst-launch-1.0 does not run ({exc})")
    m = re.search(r"GStreamer (\d+)\.(\d+)\.(\d+)", out)
    version = (int(m[1]), int(m[2]), int(m[3])) if m else None
    has_sink = subprocess.run([inspect, "unixfdsink"], capture_output=True, timeout=10).returncode == 0
    if version is not None and version[:2] < MIN_VERSION:
        v = ".".join(map(str, version))
        return GstSupport(
            version,
            has_sink,
            f"GStreamer {v} is installed; the stereo display's unixfd sockets need 1.24 or newer "
            "(Debian 12 ships 1.22: use Ubuntu 24.04, Debian 13, or the console's ROS image topics instead)",
        )
    if not has_sink:
        return GstSupport(version, False, "GStreamer has no unixfdsink element (gst-plugins-bad 1.24 or newer)")
    return GstSupport(version, True, "")


def socket_path_for(name: str, directory: str | os.PathLike[str] | None = None) -> Path:
    """The socket of a stereo-display input name.

    ``@dvrk:stereo_source:left_ar`` -> ``<dir>/dvrk-stereo_source-left_ar``.

    The display resolves its ``@dvrk:`` names itself; set ``directory`` (default ``$XDG_RUNTIME_DIR``
    or ``/tmp``) and the display's ``gst_input`` to the same socket when they differ.
    """
    base = Path(directory or os.environ.get("XDG_RUNTIME_DIR") or "/tmp")
    return base / ("dvrk-" + name.lstrip("@").replace("dvrk:", "", 1).replace(":", "-"))


class GstArStreams:
    """Left and right ghost layers on the colour key, streamed to GStreamer.

    A :class:`~dvstear.sources.base.FrameSink`.

    ``write`` takes the two key images (the ghosts alone on :data:`COLOR_KEY`). ``sink``: the
    pipeline's last element per eye, ``{eye}`` replaced by ``left``/``right`` (default: ``unixfdsink``
    on :func:`socket_path_for` of ``@dvrk:stereo_source:{eye}_ar``). ``check=False`` runs a sink on a
    GStreamer without unixfd support (the tests, with a ``filesink``). ``block``: wait for the
    pipeline instead of replacing a frame it has not taken yet (a file: every frame kept).
    """

    def __init__(
        self,
        width: int,
        height: int,
        fps: float = 30.0,
        sink: str | None = None,
        socket_dir: str | os.PathLike[str] | None = None,
        check: bool = True,
        block: bool = False,
    ) -> None:
        if check:
            support = gstreamer_support()
            if not support.ok:
                raise DvstearError(f"the stereo display's AR streams cannot run here: {support.reason}")
        launch = shutil.which("gst-launch-1.0")
        if launch is None:
            raise DvstearError("gst-launch-1.0 is not installed (apt install gstreamer1.0-tools)")
        self.block = block
        self.width, self.height = int(width), int(height)
        self.frame_bytes = self.width * self.height * 3
        self.written = 0
        self.dropped = 0
        self.sockets: dict[str, Path] = {}
        self._procs: dict[str, subprocess.Popen[bytes]] = {}
        num, den = _fraction(fps)
        for eye in ("left", "right"):
            if sink is None:
                path = socket_path_for(f"@dvrk:stereo_source:{eye}_ar", socket_dir)
                path.unlink(missing_ok=True)
                self.sockets[eye] = path
                eye_sink = f"unixfdsink socket-path={path}"
            else:
                eye_sink = sink.replace("{eye}", eye)
            pipeline = (
                f"fdsrc fd=0 blocksize={self.frame_bytes} ! rawvideoparse use-sink-caps=false width={self.width} "
                f"height={self.height} format=rgb framerate={num}/{den} ! videoconvert ! {eye_sink}"
            )
            self._procs[eye] = subprocess.Popen(
                [launch, "-q", "-e", *pipeline.split()],
                stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )

        self._queues: dict[str, queue.Queue[bytes | None]] = {eye: queue.Queue(maxsize=1) for eye in self._procs}
        self._errors: dict[str, str] = {}
        self._threads = [
            threading.Thread(target=self._pump, args=(eye,), name=f"gst-{eye}", daemon=True) for eye in self._procs
        ]
        for t in self._threads:
            t.start()

    def _pump(self, eye: str) -> None:
        p, q = self._procs[eye], self._queues[eye]
        assert p.stdin is not None
        while (data := q.get()) is not None:
            try:
                p.stdin.write(data)
                p.stdin.flush()
            except (BrokenPipeError, OSError) as exc:
                self._errors[eye] = str(exc)
                return

    def write(self, stamp_ns: int, left: U8, right: U8) -> None:
        for eye, img in (("left", left), ("right", right)):
            p = self._procs[eye]
            if p.poll() is not None or eye in self._errors:
                err = (p.stderr.read() if p.stderr and p.poll() is not None else b"").decode(errors="replace").strip()
                raise DvstearError(
                    f"the {eye} GStreamer pipeline ended (exit {p.returncode}): "
                    f"{err[-400:] or self._errors.get(eye, '')}"
                )
            if img.shape != (self.height, self.width, 3):
                raise DvstearError(
                    f"{eye} AR frame is {img.shape[1]}x{img.shape[0]}, the stream {self.width}x{self.height}"
                )
            q = self._queues[eye]
            data = np.ascontiguousarray(img).tobytes()
            if self.block:
                q.put(data)
                continue
            try:
                q.put_nowait(data)
            except queue.Full:
                try:
                    q.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass
                q.put_nowait(data)
        self.written += 1

    def close(self) -> None:
        for q in self._queues.values():
            q.put(None)  # after the frames still waiting
        for t in self._threads:
            t.join(timeout=10)
        for p in self._procs.values():
            try:
                if p.stdin is not None:
                    p.stdin.close()  # end of stream: the pipeline finishes its sink (-e)
            except OSError:
                pass
        for p in self._procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        for path in self.sockets.values():
            path.unlink(missing_ok=True)


def _fraction(fps: float) -> tuple[int, int]:
    from fractions import Fraction

    f = Fraction(float(fps)).limit_denominator(1001)
    return f.numerator, f.denominator


def key_images(
    layers: tuple[object, object] | None, width: int, height: int, key: tuple[int, int, int] = COLOR_KEY
) -> tuple[U8, U8]:
    """Each eye's ghost layer composited alone on the colour key (what the display keys out)."""
    from dvstear.render.layer import composite_layer

    out = []
    for k in range(2):
        img = np.empty((height, width, 3), np.uint8)
        img[:] = key
        if layers is not None:
            composite_layer(img, layers[k])  # type: ignore[arg-type]
        out.append(img)
    return out[0], out[1]
