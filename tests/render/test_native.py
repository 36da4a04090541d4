"""The compiled compositing kernel gives exactly the OpenCV path's pixels, and refuses bad input."""

from __future__ import annotations

import numpy as np
import pytest

from dvstear.render import native
from dvstear.render.layer import GhostLayer, composite_layer

pytestmark = pytest.mark.skipif(
    not native.available(),
    reason=f"compositing kernel not built ({native.LIBRARY}; scripts/setup.sh compiles it with gcc)",
)


def _layer(rng: np.random.Generator, scale: int, width: int, height: int) -> GhostLayer:
    """Random premultiplied tiles (keep + colour <= 255), one after another in one buffer, like the
    renderer's: bands of rows, tiles of any width (down to a few pixels), some at the frame's edges."""
    a = 1 if scale == 2 else 0
    rects = [(0, 0, 40, 16), (width - 24, 0, 24, 16), (100, 16, 6, 32), (300, 48, 200, 16)]
    rects += [(int(rng.integers(0, width - 64)) // 4 * 4, 64 + 32 * k, 64, 32) for k in range(3)]
    rects.append((8, height - 16, 2 * scale, 16))
    tiles, bufs = [], []
    for _x, _y, w, h in rects:
        tw, th = w // scale + 2 * a, h // scale + 2 * a
        keep = rng.integers(0, 256, (th, tw)).astype(np.uint8)
        keep[rng.random((th, tw)) < 0.3] = 255  # much of a tile shows no ghost
        col = (rng.random((th, tw, 3)) * (255 - keep[..., None])).astype(np.uint8)
        rgba = np.dstack([col, keep])
        bufs.append(rgba.reshape(-1))
    packed = np.concatenate(bufs)
    pos = 0
    for (x, y, w, h), b in zip(rects, bufs, strict=True):
        tw, th = w // scale + 2 * a, h // scale + 2 * a
        tiles.append((x, y, packed[pos : pos + b.size].reshape(th, tw, 4)))
        pos += b.size
    return GhostLayer((0, 0, width, height), tiles, scale, a, packed=packed)


@pytest.mark.parametrize("scale", [1, 2])
def test_kernel_equals_opencv(scale, rng):
    width, height = 640, 192
    for _ in range(5):
        layer = _layer(rng, scale, width, height)
        frame = rng.integers(0, 256, (height, width, 3)).astype(np.uint8)
        ours, ref = frame.copy(), frame.copy()
        composite_layer(ours, layer)  # the kernel
        composite_layer(ref, GhostLayer(layer.roi, layer.tiles, layer.scale, layer.apron))  # OpenCV
        assert np.array_equal(ours, ref)
        assert not np.array_equal(ours, frame)


def test_kernel_refuses_tiles_outside_the_frame_and_odd_layouts(rng):
    layer = _layer(rng, 2, 640, 192)
    frame = np.zeros((100, 640, 3), np.uint8)  # shorter than the tiles reach
    tiles = np.array([(x, y, t.shape[1] - 2, t.shape[0] - 2) for x, y, t in layer.tiles], np.int32)
    with pytest.raises(ValueError, match="outside the frame"):
        native.composite_tiles(frame, layer.packed, tiles, 2)
    with pytest.raises(ValueError, match="does not hold"):
        native.composite_tiles(np.zeros((192, 640, 3), np.uint8), layer.packed[:-4], tiles, 2)
    # a frame whose pixels are not 3 packed bytes (a channel view): declined, left to the caller
    four = np.zeros((192, 640, 4), np.uint8)
    assert not native.composite_tiles(four[..., :3], layer.packed, tiles, 2)
