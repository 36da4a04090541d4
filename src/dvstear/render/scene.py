"""An opaque, lit scene rendered offscreen from an OpenCV camera (the twin's endoscope view).

Objects are meshes with a colour (and optionally an RGB texture) placed by ``world_T_obj``;
``render`` draws them from a camera pose ``c_T_world`` with pinhole intrinsics and returns an
RGB image whose pixel (u, v) is OpenCV's pixel (u, v). Multisampling gives anti-aliased edges,
which matters for sub-pixel marker detection.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.render.gl import RenderError, load_shader, shared_context
from dvstear.render.meshes import Mesh
from dvstear.render.projection import gl_projection, gl_view

__all__ = ["SceneRenderer"]


@dataclass
class _Object:
    vao: Any
    buffers: tuple[Any, ...]
    color: tuple[float, float, float]
    texture: Any | None
    world_T_obj: NDArray[np.float64]
    visible: bool
    specular: float
    shininess: float


class SceneRenderer:
    """Offscreen renderer of opaque lit meshes at a fixed image size."""

    def __init__(self, width: int, height: int, samples: int = 4, ctx: Any | None = None) -> None:
        import moderngl

        self._mgl = moderngl
        self.ctx = ctx or shared_context()
        self.width, self.height = int(width), int(height)
        try:
            self.program = self.ctx.program(
                vertex_shader=load_shader("lit.vert"), fragment_shader=load_shader("lit.frag")
            )
        except moderngl.Error as exc:
            raise RenderError(f"lit shader failed to compile: {exc}") from exc
        size = (self.width, self.height)
        samples = min(samples, self.ctx.max_samples)
        self._fbo_ms = self.ctx.framebuffer(
            color_attachments=[self.ctx.renderbuffer(size, 4, samples=samples)],
            depth_attachment=self.ctx.depth_renderbuffer(size, samples=samples),
        )
        self._fbo = self.ctx.framebuffer(color_attachments=[self.ctx.renderbuffer(size, 4)])
        self._objects: dict[str, _Object] = {}
        self._out = np.empty((self.height, self.width, 3), dtype=np.uint8)

    def add(
        self,
        name: str,
        mesh: Mesh,
        color: ArrayLike = (0.8, 0.8, 0.8),
        texture_rgb: NDArray[np.uint8] | None = None,
        world_T_obj: ArrayLike | None = None,
        specular: float = 0.15,
        shininess: float = 24.0,
    ) -> None:
        """Add (or replace) an object; ``texture_rgb`` is an (H, W, 3) uint8 image, top row first."""
        if name in self._objects:
            self.remove(name)
        vbo = self.ctx.buffer(mesh.interleaved().tobytes())
        ibo = self.ctx.buffer(mesh.triangles.astype(np.uint32).tobytes())
        vao = self.ctx.vertex_array(
            self.program,
            [(vbo, "3f 3f 2f", "in_position", "in_normal", "in_uv")],
            index_buffer=ibo,
            index_element_size=4,
        )
        texture = None
        if texture_rgb is not None:
            img = np.ascontiguousarray(texture_rgb, dtype=np.uint8)
            texture = self.ctx.texture((img.shape[1], img.shape[0]), 3, img.tobytes())
            texture.build_mipmaps()
            texture.filter = (self._mgl.LINEAR_MIPMAP_LINEAR, self._mgl.LINEAR)
            texture.anisotropy = 8.0
        c = tuple(float(v) for v in np.asarray(color, dtype=np.float64).reshape(3))
        pose = np.eye(4) if world_T_obj is None else np.asarray(world_T_obj, dtype=np.float64)
        self._objects[name] = _Object(vao, (vbo, ibo), c, texture, pose, True, specular, shininess)  # type: ignore[arg-type]

    def remove(self, name: str) -> None:
        obj = self._objects.pop(name)
        obj.vao.release()
        for b in obj.buffers:
            b.release()
        if obj.texture is not None:
            obj.texture.release()

    def __contains__(self, name: str) -> bool:
        return name in self._objects

    def set_pose(self, name: str, world_T_obj: ArrayLike) -> None:
        self._objects[name].world_T_obj = np.asarray(world_T_obj, dtype=np.float64)

    def set_visible(self, name: str, visible: bool) -> None:
        self._objects[name].visible = visible

    def render(
        self,
        K: ArrayLike,
        c_T_world: ArrayLike,
        near: float = 0.005,
        far: float = 2.0,
        background: ArrayLike = (0.1, 0.1, 0.1),
        ambient: float = 0.25,
        falloff_m: float = 0.15,
    ) -> NDArray[np.uint8]:
        """RGB image (height, width, 3), top row first, seen from ``c_T_world`` (OpenCV camera frame)."""
        proj = gl_projection(K, self.width, self.height, near, far).astype("f4")
        view = gl_view(c_T_world)
        self._fbo_ms.use()
        bg = np.asarray(background, dtype=np.float64)
        self.ctx.clear(float(bg[0]), float(bg[1]), float(bg[2]), 1.0)
        self.ctx.enable(self._mgl.DEPTH_TEST)
        self.ctx.disable(self._mgl.CULL_FACE)
        prog = self.program
        prog["u_projection"].write(proj.T.tobytes())
        prog["u_ambient"].value = ambient
        prog["u_falloff_m"].value = falloff_m
        for obj in self._objects.values():
            if not obj.visible:
                continue
            view_model = view @ obj.world_T_obj
            normal = np.linalg.inv(view_model[:3, :3]).T
            prog["u_view_model"].write(view_model.astype("f4").T.tobytes())
            prog["u_normal_matrix"].write(normal.astype("f4").T.tobytes())
            prog["u_color"].value = obj.color
            prog["u_specular"].value = obj.specular
            prog["u_shininess"].value = obj.shininess
            if obj.texture is not None:
                obj.texture.use(0)
                prog["u_texture"].value = 0
                prog["u_use_texture"].value = 1.0
            else:
                prog["u_use_texture"].value = 0.0
            obj.vao.render()
        self.ctx.copy_framebuffer(self._fbo, self._fbo_ms)
        raw = np.frombuffer(self._fbo.read(components=3, alignment=1), dtype=np.uint8)
        # GL rows are bottom-up; flip into the preallocated top-down image
        self._out[...] = raw.reshape(self.height, self.width, 3)[::-1]
        return self._out.copy()

    def release(self) -> None:
        for name in list(self._objects):
            self.remove(name)
        self._fbo_ms.release()
        self._fbo.release()
        self.program.release()
