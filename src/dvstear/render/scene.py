"""An opaque, lit scene rendered offscreen from an OpenCV camera (the twin's endoscope view).

Objects are meshes with a colour (and optionally an RGB texture) placed by ``world_T_obj``;
``render`` draws them from a camera pose ``c_T_world`` and returns an RGB image whose pixel (u, v)
is OpenCV's pixel (u, v).

Two projections:

* pinhole (``lens=None``): intrinsics per call, multisampled (the twin's canvas path warps the
  result through the lens afterwards);
* the camera's own lens (``lens=camera``): every vertex is projected with OpenCV's distortion
  model in the vertex shader (``lit_lens.vert``), so the image is the distorted one straight away,
  at the camera's size; meshes must be tessellated (:meth:`~dvstear.render.meshes.Mesh.subdivided`).

Objects added with ``static=True`` (the task, the table) can be cached: ``render(..., cache=True)``
draws them once per camera pose into an offscreen colour and depth buffer, and every later frame
from the same pose starts from a copy of it and draws only the other objects.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.camera.model import CameraModel
from dvstear.render.gl import RenderError, load_shader, shared_context
from dvstear.render.lens import distortion_r2_max, lens_params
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
    static: bool = False
    polygon_offset: float = 0.0
    last: bool = False


class SceneRenderer:
    """Offscreen renderer of opaque lit meshes at a fixed image size."""

    def __init__(
        self,
        width: int,
        height: int,
        samples: int = 4,
        ctx: Any | None = None,
        lens: CameraModel | None = None,
        vignetting: float = 0.0,
    ) -> None:
        import moderngl

        self._mgl = moderngl
        self.ctx = ctx or shared_context()
        self.lens = lens
        if lens is not None:
            width, height = lens.width, lens.height
        self.width, self.height = int(width), int(height)
        self.vignetting = float(vignetting)
        vert = "lit.vert" if lens is None else "lit_lens.vert"
        try:
            self.program = self.ctx.program(vertex_shader=load_shader(vert), fragment_shader=load_shader("lit.frag"))
        except moderngl.Error as exc:
            raise RenderError(f"lit shader failed to compile: {exc}") from exc
        size = (self.width, self.height)
        samples = min(samples, self.ctx.max_samples)
        self.samples = samples

        def fbo() -> Any:
            return self.ctx.framebuffer(
                color_attachments=[self.ctx.renderbuffer(size, 4, samples=samples)],
                depth_attachment=self.ctx.depth_renderbuffer(size, samples=samples),
            )

        self._fbo_ms = fbo()
        # without multisampling the drawing buffer is read directly; with it, resolved into _fbo
        self._fbo = self.ctx.framebuffer(color_attachments=[self.ctx.renderbuffer(size, 4)]) if samples else None
        self._fbo_static = fbo()  # the static objects from the cached camera pose
        self._static_key: bytes | None = None
        self._objects: dict[str, _Object] = {}
        self._out = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._raw = bytearray(self.width * self.height * 3)
        if lens is not None:
            K = lens.K
            prog = self.program
            prog["u_K"].value = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
            prog["u_skew"].value = float(K[0, 1])
            prog["u_dist"].write(lens_params(lens)[5:13].astype("f4").tobytes())
            prog["u_r2_max"].value = float(distortion_r2_max(lens))
            prog["u_size"].value = (float(self.width), float(self.height))
        if self.vignetting > 0.0:
            c = (0.0, 0.0) if lens is None else (float(lens.K[0, 2]), float(lens.K[1, 2]))
            self.program["u_vignetting"].value = self.vignetting
            self.program["u_vignette"].value = (c[0], c[1], 2.0 / self.width)

    def add(
        self,
        name: str,
        mesh: Mesh,
        color: ArrayLike = (0.8, 0.8, 0.8),
        texture_rgb: NDArray[np.uint8] | None = None,
        world_T_obj: ArrayLike | None = None,
        specular: float = 0.15,
        shininess: float = 24.0,
        static: bool = False,
        polygon_offset: float = 0.0,
        anisotropy: float = 8.0,
        last: bool = False,
    ) -> None:
        """Add (or replace) an object; ``texture_rgb`` is an (H, W, 3) uint8 image, top row first.

        ``static``: part of the cached layer (see the module docstring). ``polygon_offset`` (depth
        units, negative = nearer) draws a decal over a face it lies on without moving it.
        ``anisotropy``: the texture's anisotropic filtering over its mipmaps (1: plain bilinear
        filtering, for textures without fine detail: filtering costs per pixel). ``last``: drawn
        after the others (a background: what they cover is then rejected by the depth test before
        it is shaded).
        """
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
            if anisotropy > 1.0:
                texture.build_mipmaps()
                texture.filter = (self._mgl.LINEAR_MIPMAP_LINEAR, self._mgl.LINEAR)
                texture.anisotropy = float(anisotropy)
            else:  # bilinear only: a texture without fine detail, seen without strong minification
                texture.filter = (self._mgl.LINEAR, self._mgl.LINEAR)
        r, g, b = (float(v) for v in np.asarray(color, dtype=np.float64).reshape(3))
        pose = np.eye(4) if world_T_obj is None else np.asarray(world_T_obj, dtype=np.float64)
        self._objects[name] = _Object(
            vao,
            (vbo, ibo),
            (r, g, b),
            texture,
            pose,
            True,
            specular,
            shininess,
            static,
            polygon_offset,
            last,
        )
        if static:
            self._static_key = None

    def remove(self, name: str) -> None:
        obj = self._objects.pop(name)
        if obj.static:
            self._static_key = None
        obj.vao.release()
        for b in obj.buffers:
            b.release()
        if obj.texture is not None:
            obj.texture.release()

    def __contains__(self, name: str) -> bool:
        return name in self._objects

    def set_pose(self, name: str, world_T_obj: ArrayLike) -> None:
        obj = self._objects[name]
        obj.world_T_obj = np.asarray(world_T_obj, dtype=np.float64)
        if obj.static:
            self._static_key = None

    def set_visible(self, name: str, visible: bool) -> None:
        obj = self._objects[name]
        if obj.static and obj.visible != visible:
            self._static_key = None
        obj.visible = visible

    def render(
        self,
        K: ArrayLike | None,
        c_T_world: ArrayLike,
        near: float = 0.005,
        far: float = 2.0,
        background: ArrayLike = (0.1, 0.1, 0.1),
        ambient: float = 0.25,
        falloff_m: float = 0.15,
        cache: bool = False,
        only: Collection[str] | None = None,
    ) -> NDArray[np.uint8]:
        """RGB image (height, width, 3), top row first, seen from ``c_T_world`` (OpenCV camera frame).

        ``K``: the pinhole intrinsics (ignored with a ``lens``). ``cache``: reuse the static
        objects' layer when the camera pose (and the rest of the call) is the one it was drawn from.
        ``only``: draw only these objects (visible or not; no cache).
        """
        c_T_w = np.asarray(c_T_world, dtype=np.float64)
        bg = np.asarray(background, dtype=np.float64).reshape(3)
        prog = self.program
        if self.lens is None:
            assert K is not None, "a pinhole render needs K"
            proj = gl_projection(K, self.width, self.height, near, far).astype("f4")
            prog["u_projection"].write(proj.T.tobytes())
            view = gl_view(c_T_w)
        else:
            prog["u_near_far"].value = (float(near), float(far))
            view = c_T_w
        prog["u_ambient"].value = ambient
        prog["u_falloff_m"].value = falloff_m
        self.ctx.enable(self._mgl.DEPTH_TEST)
        self.ctx.disable(self._mgl.CULL_FACE)
        if only is not None:
            chosen = {id(self._objects[n]) for n in only}
            self._fbo_ms.use()
            self.ctx.clear(float(bg[0]), float(bg[1]), float(bg[2]), 1.0)
            self._draw(view, lambda o: id(o) in chosen, force=True)
        elif cache:
            key = b"".join(
                np.ascontiguousarray(a, dtype=np.float64).tobytes()
                for a in (c_T_w, bg, [near, far, ambient, falloff_m], np.zeros(0) if K is None else K)
            )
            if key != self._static_key:
                self._fbo_static.use()
                self.ctx.clear(float(bg[0]), float(bg[1]), float(bg[2]), 1.0)
                self._draw(view, lambda o: o.static)
                self._static_key = key
            # the static layer, colour and depth, then what moves over it
            self.ctx.copy_framebuffer(self._fbo_ms, self._fbo_static)
            self._fbo_ms.use()
            self._draw(view, lambda o: not o.static)
        else:
            self._fbo_ms.use()
            self.ctx.clear(float(bg[0]), float(bg[1]), float(bg[2]), 1.0)
            self._draw(view, lambda o: True)
        if self._fbo is not None:
            self.ctx.copy_framebuffer(self._fbo, self._fbo_ms)
            src = self._fbo
        else:
            src = self._fbo_ms
        src.read_into(self._raw, components=3, alignment=1)
        raw = np.frombuffer(self._raw, dtype=np.uint8).reshape(self.height, self.width, 3)
        if self.lens is not None:
            return raw.copy()  # lit_lens.vert puts image row 0 at the framebuffer's bottom: no flip
        # GL rows are bottom-up; flip into the preallocated top-down image
        self._out[...] = raw[::-1]
        return self._out.copy()

    def _draw(self, view: NDArray[np.float64], which: Any, force: bool = False) -> None:
        prog = self.program
        lens = self.lens is not None
        ordered = [o for o in self._objects.values() if not o.last] + [o for o in self._objects.values() if o.last]
        for obj in ordered:
            if not (obj.visible or force) or not which(obj):
                continue
            view_model = view @ obj.world_T_obj
            if lens:
                prog["u_c_T_obj"].write(view_model.astype("f4").T.tobytes())
            else:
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
            if obj.polygon_offset:
                self.ctx.polygon_offset = (obj.polygon_offset, obj.polygon_offset)  # slope-scaled and constant
            obj.vao.render()
            if obj.polygon_offset:
                self.ctx.polygon_offset = (0.0, 0.0)

    def release(self) -> None:
        for name in list(self._objects):
            self.remove(name)
        self._fbo_ms.release()
        self._fbo_static.release()
        if self._fbo is not None:
            self._fbo.release()
        self.program.release()
