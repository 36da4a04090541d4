"""Compositing speed: ours against a straightforward full-frame baseline and the plain-copy floor.

Both ghosts (PSM1 and PSM3, the expert's poses along the wire-chaser run) are composited onto
stereo frames of the twin's endoscope. Three measurements in the same run:

* ``ours``: :class:`Compositor` (only the tiles the ghosts cover, per-vertex lens model, 8-bit blend
  into preallocated output buffers: includes copying each input frame to its output);
* ``baseline``: the same scene rasterised at full resolution over the whole frame, read back whole as RGBA, blended
  in float32 numpy over the whole frame (what a first implementation does);
* ``copy``: copying the two input frames to the output buffers, nothing else (memory-bandwidth floor).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["bench_composite"]


def _timeit(fn: Callable[[int], None], n: int, warmup: int = 5) -> np.ndarray:
    for i in range(warmup):
        fn(i)
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        out[i] = time.perf_counter() - t0
    return out


def _expert_scene(width: int, height: int) -> tuple[Any, Any, np.ndarray, Any, Any]:
    """The twin (wire-chaser, setup A) at ``width`` x ``height``, the expert's ghost trajectory from
    its truth at 400 stamps, and the true calibration at the start: what both benchmarks play."""
    from dvstear.chain import TaskCalibration
    from dvstear.geometry.interpolation import PoseSeries
    from dvstear.playback.trajectory import GhostTrajectory, PsmTrack
    from dvstear.sim import DVRKTwin
    from dvstear.sim.endoscope import EndoscopeConfig

    twin = DVRKTwin(task="wire-chaser", setup="A", seed=0, endoscope=EndoscopeConfig(width=width, height=height))
    truth = twin.evaluation()
    stamps = twin.epoch_ns + np.linspace(0, twin.duration_ns, 400).astype(np.int64)
    tracks = {}
    for psm in twin.psm_names:
        poses = truth.s_T_psm_many(psm, stamps)
        joints = np.stack([truth.psm_joints(psm, int(t))[0] for t in stamps])
        jaw = np.array([truth.psm_joints(psm, int(t))[1] for t in stamps])
        tracks[psm] = PsmTrack(
            psm, PoseSeries(stamps, poses), stamps, joints[:, 4:6], stamps, jaw, twin.geometry[psm], []
        )
    traj = GhostTrajectory(tracks, [], max_gap_ns=200_000_000)
    t0 = twin.epoch_ns
    cal = TaskCalibration(truth.lc_T_s(t0), truth.rc_T_s(t0), truth.ecm_T_lc, truth.ecm_T_rc, truth.cart_T_ecm(t0), {})
    return twin, truth, stamps, traj, cal


def bench_composite(
    frames: int = 300,
    width: int = 1920,
    height: int = 1080,
    samples: int = 0,
    baseline_frames: int = 30,
    layer_scale: int | str = "auto",
) -> dict[str, Any]:
    from dvstear.playback.compositor import Compositor
    from dvstear.sim.sources import SimVideoSource

    twin, truth, stamps, traj, cal = _expert_scene(width, height)
    video = SimVideoSource(twin)
    frame = video.frame_at(int(stamps[len(stamps) // 3]))
    video.stop()
    cams = (frame.left_camera, frame.right_camera)
    comp = Compositor(traj, cal, cams, samples=samples, layer_scale=layer_scale)
    renderer = comp.renderer
    # the baseline: the same ghosts at full resolution over the whole frame
    from dvstear.render.ghost import GhostRenderer

    base_renderer = GhostRenderer(cams, renderer.parts, samples=samples, layer_scale=1, ctx=renderer.ctx)
    gl = renderer.ctx.info["GL_RENDERER"]
    left, right = frame.left, frame.right
    outs = (np.empty_like(left), np.empty_like(right))
    cart_T_ecm = [truth.cart_T_ecm(int(t)) for t in stamps]
    pose_at = [comp.poses(int(t)).s_T_parts for t in stamps]
    m = len(stamps)
    coverage = []

    def ours(i: int) -> None:
        comp.composite_poses(left, right, cart_T_ecm[i % m], pose_at[i % m], out=outs)

    def copy(_i: int) -> None:
        np.copyto(outs[0], left)
        np.copyto(outs[1], right)

    f_out = [np.empty(left.shape, np.float32), np.empty(left.shape, np.float32)]

    def baseline(i: int) -> None:
        views = comp.eye_T_s(cart_T_ecm[i % m])
        for eye, (img, c_T_s) in enumerate(zip((left, right), views, strict=True)):
            layer = base_renderer.render(eye, c_T_s @ pose_at[i % m], full_frame=True)
            if layer.empty:
                np.copyto(outs[eye], img)
                continue
            rgba = layer.tiles[0][2]
            keep = rgba[..., 3:].astype(np.float32) / 255.0
            np.multiply(img, keep, out=f_out[eye])
            f_out[eye] += rgba[..., :3]
            outs[eye][...] = np.clip(f_out[eye], 0, 255).astype(np.uint8)

    t_ours = _timeit(ours, frames)
    for i in range(0, m, 10):
        ours(i)
        if comp.last_layers is not None:
            coverage.append(np.mean([lay.area_px / (width * height) for lay in comp.last_layers]))
    # correctness: ours and the baseline give the same image (up to 8-bit rounding and, with a
    # half-resolution layer, the ghosts' edges)
    ours(m // 3)
    ref = [o.copy() for o in outs]
    baseline(m // 3)
    diffs = [np.abs(ref[k].astype(np.int16) - outs[k]) for k in range(2)]
    t_base = _timeit(baseline, baseline_frames, warmup=2)
    t_copy = _timeit(copy, frames)
    comp.release()
    base_renderer.release()
    return {
        "resolution": [width, height],
        "frames": frames,
        "msaa_samples": renderer.samples,
        "layer_scale": renderer.layer_scale,
        "gl_renderer": gl,
        "stereo_fps": float(1.0 / np.mean(t_ours)),
        "latency_ms": {"median": float(np.median(t_ours) * 1e3), "p99": float(np.percentile(t_ours, 99) * 1e3)},
        "baseline_stereo_fps": float(1.0 / np.mean(t_base)),
        "copy_stereo_fps": float(1.0 / np.mean(t_copy)),
        "tile_fraction_of_frame_mean": float(np.mean(coverage)) if coverage else 0.0,
        "max_abs_difference_to_baseline": max(int(d.max()) for d in diffs),
        "mean_abs_difference_to_baseline": float(np.mean([d.mean() for d in diffs])),
    }


def bench_play(
    frames: int = 60, width: int = 960, height: int = 540, samples: int = 0, output: str = "mp4"
) -> dict[str, Any]:
    """The playback loop from the video source to the AR output, stage by stage, one frame at a time.

    ``read``: the twin's stereo frame at the next stamp (its fast renderer: what a live camera's
    decoding costs a real source); ``composite``: both ghosts onto it, in place (the source owns
    no reference to its frames); ``output``: ``mp4`` (left and right files, libx264 through
    PyAV, as ``dvstear play --out`` writes them) or ``none``. The endoscope still, the ghosts
    following the expert's run. Per stage: median and p99 ms; ``stereo_fps`` over the whole loop.
    """
    import tempfile

    from dvstear.playback.compositor import Compositor
    from dvstear.playback.outputs import StereoMp4Output
    from dvstear.sim.sources import SimVideoSource

    twin, truth, _stamps, traj, cal = _expert_scene(width, height)
    t0 = twin.epoch_ns
    video = SimVideoSource(twin)
    first = video.frame_at(t0)
    comp = Compositor(traj, cal, (first.left_camera, first.right_camera), samples=samples)
    gl = comp.renderer.ctx.info["GL_RENDERER"]
    stages: dict[str, list[float]] = {"read": [], "composite": [], "output": []}
    with tempfile.TemporaryDirectory() as tmp:
        out = StereoMp4Output(tmp, width, height, 15.0, eyes=("left", "right")) if output == "mp4" else None
        start = t0 + 2_000_000_000
        total = []
        for i in range(frames + 5):
            stamp = start + i * 66_666_667
            a = time.perf_counter()
            frame = video.frame_at(stamp, i)
            b = time.perf_counter()
            left, right = comp.composite(frame.left, frame.right, truth.cart_T_ecm(stamp), stamp, in_place=frame.owned)
            c = time.perf_counter()
            if out is not None:
                out.write(stamp, left, right)
            d = time.perf_counter()
            if i >= 5:  # after the warm-up (shaders, the encoder's first frames)
                stages["read"].append(b - a)
                stages["composite"].append(c - b)
                stages["output"].append(d - c)
                total.append(d - a)
        if out is not None:
            out.close()
    video.stop()
    comp.release()
    return {
        "resolution": [width, height],
        "frames": frames,
        "output": output,
        "gl_renderer": gl,
        "stereo_fps": float(1.0 / np.mean(total)),
        "latency_ms": {
            k: {"median": float(np.median(v) * 1e3), "p99": float(np.percentile(v, 99) * 1e3)}
            for k, v in {**stages, "total": total}.items()
        },
    }
