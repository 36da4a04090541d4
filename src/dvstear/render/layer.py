"""The ghost layer of one eye (tiles of premultiplied colour and how much video to keep), and blending it.

Blending is ``frame = frame * keep + premultiplied`` on the tiles only, in place: the compiled
kernel (:mod:`dvstear.render.native`) where it is built, else a few 8-bit OpenCV operations per
tile (same pixels).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from dvstear.render import native

U8 = NDArray[np.uint8]

__all__ = ["GhostLayer", "composite_layer", "composite_scratch", "upsample_layer"]


@dataclass
class GhostLayer:
    """The ghosts of one eye, as tiles: ``(x0, y0, rgba)`` with ``rgba`` an (h, w, 4) uint8 view of
    premultiplied colour and, in alpha, how much of the video to keep (255 = all of it).

    ``roi`` (x0, y0, w, h) bounds the tiles. With ``scale`` 2 the tiles hold the layer at half the
    image's resolution (``x0, y0`` stay in image pixels) with an ``apron`` of one layer pixel all
    round (tile pixel a + j is image pixel x0 + 2j), and compositing upsamples them
    (:func:`upsample_layer`); the apron holds the neighbours the upsampling needs at tile edges, so
    ghosts crossing from one band of tiles into the next show no seam.
    The views are into the renderer's buffers, valid until its next ``render`` of the same eye.
    """

    roi: tuple[int, int, int, int]
    tiles: list[tuple[int, int, U8]]
    scale: int = 1
    #: layer pixels of margin round each tile (at half resolution: the upsampling's neighbours)
    apron: int = 0
    #: all tiles' pixels one after another (the buffer the tiles are views of), when they are so
    packed: U8 | None = None

    @property
    def empty(self) -> bool:
        return not self.tiles

    @property
    def area_px(self) -> int:
        """Image pixels the tiles cover."""
        a2 = 2 * self.apron
        return sum((t[2].shape[0] - a2) * (t[2].shape[1] - a2) for t in self.tiles) * self.scale**2

    def opacity(self, width: int, height: int) -> NDArray[np.float32]:
        """Opacity (0..1) over a whole image of ``width`` x ``height`` (for tests and analysis)."""
        out = np.zeros((height, width), np.float32)
        for x0, y0, rgba in self.tiles:
            if self.scale != 1:
                rgba = upsample_layer(rgba, apron=self.apron)
            keep = rgba[..., 3]
            h, w = keep.shape[:2]
            out[y0 : y0 + h, x0 : x0 + w] = 1.0 - keep / 255.0
        return out


class _Scratch:
    """Preallocated per-thread buffers for :func:`composite_layer`."""

    def __init__(self, size: int) -> None:
        self.keep = np.empty(size, np.uint8)
        self.rgb = np.empty(size, np.uint8)
        self.keep1 = np.empty(size // 3 + 1, np.uint8)
        self.up = np.empty(size // 3 * 4 + 4, np.uint8)


def composite_layer(frame: U8, layer: GhostLayer, scratch: _Scratch | None = None) -> U8:
    """``frame = frame * keep + premultiplied`` on the layer's tiles, in place; returns ``frame``.

    ``scratch`` (from :func:`composite_scratch`) avoids allocations per call. Uses the compiled
    kernel (:mod:`dvstear.render.native`) where it is built, else OpenCV (same results).
    """
    if layer.empty:
        return frame
    if layer.packed is not None and native.available():
        a, s = layer.apron, layer.scale
        tiles = np.array(
            [(x0, y0, t.shape[1] - 2 * a, t.shape[0] - 2 * a) for x0, y0, t in layer.tiles], dtype=np.int32
        )
        if native.composite_tiles(frame, layer.packed, tiles, s):
            return frame
    for x0, y0, rgba in layer.tiles:
        if layer.scale != 1:
            th, tw = rgba.shape[:2]
            n4 = th * tw * 16
            if scratch is None or scratch.up.size < n4:
                scratch = _Scratch(n4)
            rgba = upsample_layer(rgba, scratch.up[:n4].reshape(th * 2, tw * 2, 4), layer.apron)
        h, w = rgba.shape[:2]
        n = h * w * 3
        if scratch is None or scratch.keep.size < n:
            scratch = _Scratch(n)
        keep = scratch.keep[:n].reshape(h, w, 3)
        rgb = scratch.rgb[:n].reshape(h, w, 3)
        view = frame[y0 : y0 + h, x0 : x0 + w]
        # split the tile (three cheap passes; cv2.mixChannels does it in one, three times slower)
        cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB, dst=rgb)
        cv2.extractChannel(rgba, 3, dst=scratch.keep1[: h * w].reshape(h, w))
        cv2.merge([scratch.keep1[: h * w].reshape(h, w)] * 3, dst=keep)
        cv2.multiply(view, keep, dst=view, scale=1.0 / 255.0)
        cv2.add(view, rgb, dst=view)
    return frame


def upsample_layer(rgba: U8, dst: U8 | None = None, apron: int = 0) -> U8:
    """A half-resolution layer tile at full resolution: layer pixel j becomes pixel 2j, pixels in between
    interpolated (OpenCV's ``pyrUp``: a little smoother than bilinear and 40 % faster here).

    ``dst`` (twice the tile's size) receives the result; the view returned leaves out the
    ``apron`` (layer pixels round the tile, there only as neighbours for the interpolation).
    """
    h, w = rgba.shape[:2]
    if dst is None:
        dst = np.empty((2 * h, 2 * w, rgba.shape[2]), np.uint8)
    cv2.pyrUp(rgba, dst=dst, dstsize=(2 * w, 2 * h))
    a = 2 * apron
    return dst[a : 2 * h - a, a : 2 * w - a]


def composite_scratch(width: int, height: int) -> _Scratch:
    """Buffers for :func:`composite_layer` on images up to ``width`` x ``height``."""
    return _Scratch(width * height * 3)
