"""Headless OpenGL contexts (ModernGL on EGL; Mesa's llvmpipe where there is no GPU)."""

from __future__ import annotations

import logging
import os
import threading
from functools import lru_cache
from typing import Any

from dvstear.errors import DvstearError

log = logging.getLogger(__name__)

__all__ = ["RenderError", "create_context", "flush", "load_shader", "shared_context"]

_local = threading.local()


class RenderError(DvstearError):
    """No OpenGL context can be created, or a shader failed."""


def create_context() -> Any:
    """A standalone OpenGL 3.3+ context on EGL (no display needed).

    ``DVSTEAR_GL_BACKEND`` selects another ModernGL backend (``x11`` for a window system).
    """
    try:
        import moderngl
    except ImportError as exc:
        raise RenderError("moderngl is not installed; run `make setup`") from exc
    backend = os.environ.get("DVSTEAR_GL_BACKEND", "egl")
    try:
        ctx = moderngl.create_context(standalone=True, backend=backend, require=330)  # type: ignore[arg-type]
    except Exception as exc:
        raise RenderError(
            f"cannot create a headless OpenGL context with backend '{backend}' ({exc}); "
            "on Debian install libegl1 and libgl1-mesa-dri (scripts/apt-packages.txt)"
        ) from exc
    log.info("OpenGL %s on %s", ctx.info["GL_VERSION"], ctx.info["GL_RENDERER"])
    return ctx


def shared_context() -> Any:
    """The calling thread's one OpenGL context, created on first use.

    All renderers of a thread share it: standalone contexts are not made current when used, so
    two of them in one thread would draw into each other's state (and can crash the driver).
    """
    ctx = getattr(_local, "ctx", None)
    if ctx is None:
        ctx = _local.ctx = create_context()
    return ctx


@lru_cache(maxsize=32)
def load_shader(name: str) -> str:
    """Source of ``render/shaders/<name>``, its ``#include "file"`` lines replaced by that file's source.

    (GLSL 3.30 has no include; the lens model is written once, in ``lens.glsl``.)
    """
    import re
    from importlib.resources import files

    try:
        text = (files("dvstear.render") / "shaders" / name).read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise RenderError(f"shader {name} not found in the package") from exc
    return re.sub(r'^#include "([^"]+)"[ \t]*$', lambda m: load_shader(m.group(1)), text, flags=re.M)


@lru_cache(maxsize=1)
def _gl_flush() -> Any:
    """``glFlush`` of the current context, or None.

    Written by hand because ModernGL exposes ``glFinish`` but not ``glFlush``; the entry point comes
    from the window-system library (EGL, else GLX), whose dispatch targets the thread's context.
    """
    import ctypes

    for lib, getter in (("libEGL.so.1", "eglGetProcAddress"), ("libGL.so.1", "glXGetProcAddress")):
        try:
            get = getattr(ctypes.CDLL(lib), getter)
        except (OSError, AttributeError):
            continue
        get.restype = ctypes.c_void_p
        get.argtypes = [ctypes.c_char_p]
        addr = get(b"glFlush")
        if addr:
            return ctypes.CFUNCTYPE(None)(addr)
    log.info("glFlush not found: rendering starts only when its results are read")
    return None


def flush() -> None:
    """Hand the commands issued so far to the driver without waiting for them (``glFlush``).

    With Mesa's llvmpipe this starts rasterising on its own threads at once, so the caller can do
    CPU work (blending the other eye) while the ghosts are drawn.
    """
    fn = _gl_flush()
    if fn is not None:
        fn()
