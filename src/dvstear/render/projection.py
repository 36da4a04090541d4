"""OpenGL view and projection matrices from an OpenCV camera (pinhole intrinsics, optical frame).

OpenCV's camera frame is x right, y down, z forward; OpenGL's eye frame is x right, y up, z
backwards. The projection maps OpenCV pixel centres (integer coordinates) to the centres of the
framebuffer's pixels, with the image's top row read back first (see :func:`read_image_rows`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.errors import DvstearError
from dvstear.geometry.transforms import check_transform

Array = NDArray[np.float64]

#: ``gl_T_cv``: from the OpenCV optical frame to the OpenGL eye frame.
GL_T_CV = np.diag([1.0, -1.0, -1.0, 1.0])

__all__ = ["GL_T_CV", "gl_projection", "gl_view"]


def gl_projection(K: ArrayLike, width: int, height: int, near: float, far: float) -> Array:
    """OpenGL projection matrix (4, 4) for a pinhole camera ``K`` (pixels), near/far planes (metres).

    Derived so that a point at OpenCV pixel ``(u, v)`` lands on the centre of framebuffer pixel
    ``(u, height - 1 - v)``; with rows read back bottom-up and flipped, pixel (u, v) of the
    image is exactly OpenCV's (u, v).
    """
    k = np.asarray(K, dtype=np.float64)
    if not 0.0 < near < far:
        raise DvstearError(f"near and far planes must satisfy 0 < near < far, got {near}, {far}")
    fx, s, cx = k[0, 0], k[0, 1], k[0, 2]
    fy, cy = k[1, 1], k[1, 2]
    proj = np.zeros((4, 4))
    proj[0, 0] = 2.0 * fx / width
    proj[0, 1] = -2.0 * s / width  # skew acts on y_gl = -y
    proj[0, 2] = 1.0 - (2.0 * cx + 1.0) / width
    proj[1, 1] = 2.0 * fy / height
    proj[1, 2] = (2.0 * cy + 1.0) / height - 1.0
    proj[2, 2] = -(far + near) / (far - near)
    proj[2, 3] = -2.0 * far * near / (far - near)
    proj[3, 2] = -1.0
    return proj


def gl_view(c_T_world: ArrayLike) -> Array:
    """OpenGL view matrix for a camera whose pose in the world is given as ``c_T_world`` (OpenCV frame)."""
    return GL_T_CV @ check_transform(c_T_world, name="c_T_world")
