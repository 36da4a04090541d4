"""The lens model of the ghost shader, in plain numpy: what ``shaders/ghost.vert`` computes, on the CPU.

The shader distorts every vertex with OpenCV's model (``k1 k2 p1 p2 k3 k4 k5 k6``) up to a trusted
radius (:func:`distortion_r2_max`) and continues it linearly beyond, where a polynomial lens
model would fold back into the image. Coverage (:mod:`dvstear.render.coverage`) and the tests
project with these functions, so CPU and GPU agree to rounding.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.camera.model import CameraModel

Array = NDArray[np.float64]

__all__ = ["distortion_r2_max", "distortion_shift", "lens_params", "pixels_from_normalized", "project_capped"]


def distortion_shift(x: Array, y: Array, D: Array, r2_max: ArrayLike) -> tuple[Array, Array]:
    """CPU twin of the shader's ``distortion_shift`` (same capping), vectorised.

    ``D`` holds the lens coefficients in its last axis (up to 8: k1 k2 p1 p2 k3 k4 k5 k6); leading
    axes broadcast against ``x`` and ``y`` as ``r2_max`` does (one camera per row, for instance).
    """
    D = np.asarray(D, dtype=np.float64)
    d = np.zeros((*D.shape[:-1], 8))
    d[..., : min(8, D.shape[-1])] = D[..., :8]
    k1, k2, p1, p2, k3, k4, k5, k6 = np.moveaxis(d, -1, 0)
    r2 = x * x + y * y
    # beyond r2_max the point is pulled in to r2_max (and the shift scaled back out by 1 / s)
    capped = np.maximum(r2, r2_max)
    s = np.sqrt(np.divide(r2_max, capped, out=capped))
    xs, ys = x * s, y * s
    r2 = np.minimum(r2, r2_max)
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6) - 1
    two_xy = 2 * xs * ys
    dx = xs * radial + p1 * two_xy + p2 * (r2 + 2 * xs * xs)
    dy = ys * radial + p1 * (r2 + 2 * ys * ys) + p2 * two_xy
    return dx / s, dy / s


def distortion_r2_max(camera: CameraModel, margin: float = 1.15) -> float:
    """Squared normalised radius up to which the lens model is trusted: the image border's, plus a margin.

    Beyond it a polynomial lens model can fold back into the image; the renderer continues the
    distortion linearly there instead (everything beyond lies outside the image anyway).
    """
    w, h = camera.width, camera.height
    t = np.linspace(0.0, 1.0, 33)
    border = np.concatenate(
        [
            np.stack([t * (w - 1), np.zeros_like(t)], 1),
            np.stack([t * (w - 1), np.full_like(t, h - 1)], 1),
            np.stack([np.zeros_like(t), t * (h - 1)], 1),
            np.stack([np.full_like(t, w - 1), t * (h - 1)], 1),
        ]
    )
    xy = camera.undistort_pixels(border)
    return float(np.max(np.sum(xy * xy, axis=1)) * margin * margin)


def pixels_from_normalized(x: Array, y: Array, K: Array, D: Array, r2_max: ArrayLike) -> Array:
    """Pixels (..., 2) of normalised coordinates through the shader's lens model; ``K`` holds
    fx fy cx cy skew in its last axis (leading axes broadcast, as for :func:`distortion_shift`)."""
    sx, sy = distortion_shift(x, y, D, r2_max)
    x, y = x + sx, y + sy
    fx, fy, cx, cy, skew = np.moveaxis(np.asarray(K, dtype=np.float64), -1, 0)
    return np.stack([fx * x + skew * y + cx, fy * y + cy], axis=-1)


def project_capped(camera: CameraModel, p_c: Array, r2_max: float) -> Array:
    """Pixels of camera-frame points (N, 3) exactly as the ghost shader computes them (z > 0)."""
    K = camera.K
    z = p_c[:, 2]
    return pixels_from_normalized(
        p_c[:, 0] / z, p_c[:, 1] / z, np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]]), camera.D, r2_max
    )


def lens_params(camera: CameraModel) -> Array:
    """One row (16,) per camera, as coverage packs them: fx fy cx cy skew, 8 lens terms, r2_max, width, height."""
    K = camera.K
    d = np.zeros(8)
    d[: min(8, len(camera.D))] = camera.D[:8]
    d = d.astype(np.float32).astype(np.float64)  # as the shader sees them (float32 uniforms)
    return np.array(
        [K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], *d, distortion_r2_max(camera), camera.width, camera.height]
    )
