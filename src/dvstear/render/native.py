"""The compiled compositing kernel (``csrc/composite.c``), when it is built; else nothing.

``scripts/setup.sh`` compiles it into ``render/_composite.so`` where a C compiler exists. Without
it, :func:`dvstear.render.layer.composite_layer` uses OpenCV (same results, about half the
speed). ``DVSTEAR_NATIVE=0`` turns the kernel off.
"""

from __future__ import annotations

import ctypes
import logging
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

__all__ = ["LIBRARY", "available", "composite_tiles"]

LIBRARY = Path(__file__).with_name("_composite.so")


@lru_cache(maxsize=1)
def _kernel() -> Any:
    if os.environ.get("DVSTEAR_NATIVE", "1") == "0" or not LIBRARY.is_file():
        return None
    try:
        fn = ctypes.CDLL(str(LIBRARY)).dv_composite_tiles
    except (OSError, AttributeError) as exc:
        log.warning("compositing kernel %s not loaded (%s); using OpenCV", LIBRARY, exc)
        return None
    fn.restype = ctypes.c_int
    fn.argtypes = [
        ctypes.c_void_p,
        ctypes.c_int64,
        ctypes.c_int32,
        ctypes.c_int32,
        ctypes.c_void_p,
        ctypes.c_void_p,
        ctypes.c_int32,
        ctypes.c_int32,
    ]
    return fn


def available() -> bool:
    return _kernel() is not None


def composite_tiles(frame: NDArray[np.uint8], packed: NDArray[np.uint8], tiles: NDArray[np.int32], scale: int) -> bool:
    """Blend ``packed`` tiles (see ``composite.c``) into ``frame`` in place; False when the kernel is
    not available or the frame's layout does not suit it (the caller then uses OpenCV)."""
    fn = _kernel()
    if fn is None:
        return False
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3 or frame.strides[1:] != (3, 1):
        return False
    if not frame.flags.writeable or not packed.flags.c_contiguous or not tiles.flags.c_contiguous:
        return False
    if tiles.dtype != np.int32 or tiles.ndim != 2 or tiles.shape[1] != 4 or packed.dtype != np.uint8:
        return False
    a = 1 if scale == 2 else 0
    if int(((tiles[:, 2].astype(np.int64) + 2 * a) * (tiles[:, 3] + 2 * a)).sum()) * 4 != packed.size:
        raise ValueError("compositing kernel: the packed layer does not hold the tiles given")
    rc = fn(
        frame.ctypes.data,
        frame.strides[0],
        frame.shape[1],
        frame.shape[0],
        packed.ctypes.data,
        tiles.ctypes.data,
        len(tiles),
        scale,
    )
    if rc == -2:
        raise MemoryError("compositing kernel: out of memory")
    if rc != 0:
        raise ValueError("compositing kernel: a tile lies outside the frame")
    return True
