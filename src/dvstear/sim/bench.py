"""The twin's stereo video speed: the fast renderer against the canvas renderer, in the same run.

For each size, both renderers draw the scripted wire-chaser from setup A, frame after frame (33 ms
of the twin's time apart, the instruments moving), with the endoscope still and with it moving
(a slow continuous ECM move, so that every frame is seen from a new pose and the fast renderer's
cached static scene is redrawn every frame). Each figure is the median of three timed batches
after a warm-up, so one slow moment on a shared machine does not decide it.
"""

from __future__ import annotations

import platform
import time
from typing import Any

import numpy as np

__all__ = ["bench_sim"]


def _fps(renderer: Any, start_ns: int, frames: int, batches: int = 3) -> float:
    renderer.render(start_ns, 0)  # warm up: shaders, caches, the first static layer
    rates = []
    k = 1
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(frames):
            renderer.render(start_ns + k * 33_333_333, k)
            k += 1
        rates.append(frames / (time.perf_counter() - t0))
    return float(np.median(rates))


def bench_sim(
    sizes: tuple[tuple[int, int], ...] = ((960, 540), (1920, 1080)),
    frames: int = 20,
    old_frames: int = 4,
    old: bool = True,
    progress: Any = None,
) -> dict[str, Any]:
    """``{"stereo_fps": {size: fps}, "old_stereo_fps": {...}, "ecm_moving": false, "moving": {... true}}``."""
    from dvstear.sim import DVRKTwin
    from dvstear.sim.endoscope import EndoscopeConfig
    from dvstear.sim.render import EndoscopeRenderer
    from dvstear.sim.twin import EcmMove

    say = progress or (lambda _m: None)
    # a slow pan and roll of the endoscope over the whole measurement (the task kept in view)
    moving = (EcmMove(0.5, 120.0, (0.08, 0.04, 0.0, 0.5)),)
    runs: dict[bool, dict[str, dict[str, float]]] = {}
    gl = ""
    for ecm_moving in (False, True):
        out: dict[str, dict[str, float]] = {"stereo_fps": {}, "old_stereo_fps": {}}
        for w, h in sizes:
            key = f"{w}x{h}"
            for kind, n in (("fast", frames), ("canvas", old_frames)):
                if kind == "canvas" and not old:
                    continue
                twin = DVRKTwin(
                    task="wire-chaser",
                    setup="A",
                    endoscope=EndoscopeConfig(width=w, height=h, renderer=kind),
                    ecm_moves=moving if ecm_moving else (),
                )
                renderer = EndoscopeRenderer(twin)
                gl = renderer.ctx.info["GL_RENDERER"]
                say(f"{kind} renderer, {key}, endoscope {'moving' if ecm_moving else 'still'}")
                fps = _fps(renderer, twin.epoch_ns + 1_000_000_000, n)
                renderer.release()
                out["stereo_fps" if kind == "fast" else "old_stereo_fps"][key] = fps
        runs[ecm_moving] = out

    def doc(ecm_moving: bool) -> dict[str, Any]:
        r = runs[ecm_moving]
        d: dict[str, Any] = {"stereo_fps": r["stereo_fps"], "ecm_moving": ecm_moving}
        if old:
            d["old_stereo_fps"] = r["old_stereo_fps"]
            d["speedup"] = {k: r["stereo_fps"][k] / r["old_stereo_fps"][k] for k in r["stereo_fps"]}
        return d

    return {
        **doc(False),
        "moving": doc(True),
        "frames": frames,
        "old_frames": old_frames,
        "gl_renderer": gl,
        "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}, python {platform.python_version()}",
    }
