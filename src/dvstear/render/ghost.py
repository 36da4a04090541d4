"""Semi-transparent ghost instruments over the raw stereo endoscope video.

Design for speed (the compositor runs at the video rate on every frame of both eyes; on a
2-core CPU with Mesa's llvmpipe it composites both ghosts onto stereo 1080p frames in ~4 ms):

* the lens model is applied per vertex in the vertex shader (``shaders/ghost.vert``), so the
  overlay is drawn straight into the distorted image: no full-frame remap;
* coverage: the CPU projects points along each part's bounding prism for both eyes at once and
  keeps only the 64-row bands, split into runs ("tiles"), that the ghosts can touch; only those
  are reset, read back and blended, so the work is proportional to what the ghosts cover;
* without multisampling each eye draws into its own persistent whole-image target that is never
  cleared whole per frame (llvmpipe clears every bin of a framebuffer, touched or not): the tiles
  are reset by upload and each frame draws in its own slice of the depth range, nearer than all
  earlier frames; with multisampling a region-of-interest target from a few size buckets is
  cleared and resolved instead;
* all parts of all PSMs are one vertex buffer with a part index per vertex, drawn in one call per
  eye with the parts' poses, colours and visibility as uniforms (one program per eye keeps its
  camera model);
* :meth:`GhostRenderer.submit` starts an eye and :meth:`GhostRenderer.collect` reads it, so the
  GL driver rasterises one eye (on its own threads) while the caller copies or blends the other;
* above 1280 px wide the layer is drawn at half resolution (4x fewer fragments) and upsampled
  when blending; its tiles carry a one-pixel apron so the upsampling never sees a tile edge;
* the shader writes premultiplied colour and, in alpha, how much of the video to keep; blending
  is a few in-place 8-bit OpenCV operations per tile.

Depth between parts is correct (depth test on the nearest surface), so a ghost never shows its
own hidden surfaces. Frames are RGB, top row first; pixel (u, v) is OpenCV's (u, v).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.camera.model import CameraModel
from dvstear.errors import DvstearError
from dvstear.render.coverage import TileCoverage
from dvstear.render.gl import RenderError, flush, load_shader, shared_context
from dvstear.render.layer import GhostLayer
from dvstear.render.lens import distortion_r2_max
from dvstear.render.meshes import Mesh

Array = NDArray[np.float64]
U8 = NDArray[np.uint8]

__all__ = [
    "GhostPart",
    "GhostRenderer",
    "GhostStyle",
]

MAX_PARTS = 16  # as in the shaders
#: default colours per PSM (RGB 0..1): PSM1 cyan-blue, PSM2 amber, PSM3 green
PSM_COLORS: dict[str, tuple[float, float, float]] = {
    "PSM1": (0.25, 0.75, 1.0),
    "PSM2": (1.0, 0.7, 0.2),
    "PSM3": (0.35, 1.0, 0.45),
}


@dataclass
class GhostStyle:
    """How ghosts look: colour per PSM, opacity per part, visibility per part or PSM."""

    colors: dict[str, tuple[float, float, float]] = field(default_factory=lambda: dict(PSM_COLORS))
    opacity: dict[str, float] = field(
        default_factory=lambda: {"shaft": 0.28, "body": 0.4, "jaw_left": 0.5, "jaw_right": 0.5}
    )
    hidden: set[str] = field(default_factory=set)  # "PSM3" or "PSM1/shaft"
    ambient: float = 0.35
    rim: float = 0.6
    specular: float = 0.35

    def color(self, psm: str) -> tuple[float, float, float]:
        return self.colors.get(psm, (0.9, 0.9, 0.9))

    def visible(self, psm: str, part: str) -> bool:
        return psm not in self.hidden and f"{psm}/{part}" not in self.hidden


@dataclass(frozen=True)
class GhostPart:
    """One rigid part of one instrument: its mesh in its own frame."""

    psm: str
    name: str
    mesh: Mesh


DEPTH_EPOCHS = 64  # frames per whole clear of a persistent target (each gets 1/64 of the depth range)
GL_CLIP_DISTANCE0 = 0x3000


class _Eye:
    def __init__(self, camera: CameraModel) -> None:
        self.camera = camera
        self.r2_max = distortion_r2_max(camera)
        d = np.zeros(8)
        d[: min(8, len(camera.D))] = camera.D[:8]
        self.dist = d.astype("f4").tobytes()
        self.rgba = np.empty(camera.width * camera.height * 4, dtype=np.uint8)
        self.target: tuple[Any, Any, Any] | None = None  # colour texture, depth, framebuffer (no MSAA)
        self.epoch = 0  # depth range of the next frame (see GhostRenderer._begin_persistent)
        self.pending: _Pending | None = None
        self.plan: tuple[Any, Any, list[tuple[int, int, int, int]], bool] | None = None


@dataclass
class _Pending:
    """What :meth:`GhostRenderer.submit` drew for one eye, until :meth:`GhostRenderer.collect` reads it."""

    rects: list[tuple[int, int, int, int]]
    roi: tuple[int, int, int, int]
    fbo: Any
    origin: tuple[int, int]


class GhostRenderer:
    """Renders the ghost parts for the two eyes of a stereo endoscope (or one camera).

    ``parts`` fixes the set of parts (at most 16); per frame, :meth:`render` takes one pose
    ``c_T_part`` per part (OpenCV camera frame) and returns the eye's :class:`GhostLayer`. For
    speed, :meth:`prepare` takes the poses of all eyes at once, then :meth:`submit` and
    :meth:`collect` draw and read each eye, leaving the caller free in between.
    ``layer_scale`` 2 (or ``"auto"``: 2 above 1280 px wide) draws the layer at half resolution.
    ``samples`` > 1 turns on multisampling (smoother edges; the resolve then costs the whole ROI).
    ``cull_back_faces`` needs closed meshes wound counter-clockwise seen from outside (the procedural
    parts are; :func:`~dvstear.render.instrument.load_cad_parts` repairs CAD meshes to be).
    """

    def __init__(
        self,
        cameras: tuple[CameraModel, ...],
        parts: list[GhostPart],
        style: GhostStyle | None = None,
        samples: int = 0,
        near_m: float = 0.002,
        far_m: float = 2.0,
        pad_px: int = 4,
        bucket_px: int = 128,
        cull_back_faces: bool = True,
        layer_scale: int | str = 1,
        ctx: Any | None = None,
    ) -> None:
        import moderngl

        if not parts:
            raise DvstearError("a ghost renderer needs at least one part")
        if len(parts) > MAX_PARTS:
            raise DvstearError(f"at most {MAX_PARTS} ghost parts, got {len(parts)}")
        self._mgl = moderngl
        self.ctx = ctx or shared_context()
        self.parts = list(parts)
        self.style = style or GhostStyle()
        self.near_m, self.far_m = float(near_m), float(far_m)
        self.pad_px, self.bucket_px = int(pad_px), int(bucket_px)
        self.cull_back_faces = bool(cull_back_faces)
        if layer_scale == "auto":
            # half resolution above 1280 px wide: 4x fewer fragments to rasterise, reset and read back,
            # upsampled when blending; at 1080p the edges come out smoother than a full-resolution
            # layer without multisampling (and close to MSAA 4), and compositing is ~30 % faster
            layer_scale = 2 if max(c.width for c in cameras) > 1280 else 1
        if layer_scale not in (1, 2):
            raise DvstearError(f"layer_scale must be 1, 2 or 'auto', got {layer_scale!r}")
        self.layer_scale = int(layer_scale)
        if any(c.width % 2 or c.height % 2 for c in cameras) and self.layer_scale == 2:
            self.layer_scale = 1
        self.apron = 1 if self.layer_scale > 1 else 0  # layer pixels read round each tile
        self.samples = min(int(samples), self.ctx.max_samples) if samples > 1 else 0
        self.eyes = [_Eye(c) for c in cameras]
        try:
            # one program per eye: the eye's camera model is set once, not on every frame
            self.programs = [
                self.ctx.program(vertex_shader=load_shader("ghost.vert"), fragment_shader=load_shader("ghost.frag"))
                for _ in cameras
            ]
        except moderngl.Error as exc:
            raise RenderError(f"ghost shader failed to compile: {exc}") from exc
        data, tris = [], []
        offset = 0
        for i, part in enumerate(self.parts):
            m = part.mesh
            data.append(np.hstack([m.positions, m.normals, np.full((len(m.positions), 1), i, np.float32)]))
            tris.append(m.triangles + offset)
            offset += len(m.positions)
        self.tiles = TileCoverage(
            cameras, [(p.psm, p.name, p.mesh.positions) for p in self.parts], pad_px=self.pad_px, near_m=self.near_m
        )
        self._vbo = self.ctx.buffer(np.concatenate(data).astype("f4").tobytes())
        self._ibo = self.ctx.buffer(np.concatenate(tris).astype(np.uint32).tobytes())
        self._vaos = [
            self.ctx.vertex_array(
                prog,
                [(self._vbo, "3f 3f 1f", "in_position", "in_normal", "in_part")],
                index_buffer=self._ibo,
                index_element_size=4,
            )
            for prog in self.programs
        ]
        for prog, e in zip(self.programs, self.eyes, strict=True):
            K = e.camera.K
            prog["u_K"].value = (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
            prog["u_skew"].value = K[0, 1]
            prog["u_dist"].write(e.dist)
            prog["u_r2_max"].value = e.r2_max
            prog["u_near_far"].value = (self.near_m, self.far_m)
        self._u_pose = [prog["u_c_T_part"] for prog in self.programs]
        self._u_visible = [prog["u_visible"] for prog in self.programs]
        self._u_depth = [prog["u_depth"] for prog in self.programs]
        self._u_roi = [prog["u_roi"] for prog in self.programs]
        self._fbos: OrderedDict[tuple[int, int], tuple[Any, Any, tuple[Any, ...]]] = OrderedDict()
        self._visible = np.zeros(MAX_PARTS, dtype="f4")
        self._frame_visible = np.zeros(MAX_PARTS, dtype="f4")
        self._blank = np.zeros(0, np.uint8)
        self._roi_resolve: Any = None
        self._colors = np.zeros((MAX_PARTS, 4), dtype="f4")
        self._mats = np.zeros((MAX_PARTS, 4, 4), dtype="f4")
        self.apply_style()

    # -- configuration ---------------------------------------------------------------------------------
    def apply_style(self, style: GhostStyle | None = None) -> None:
        """Colours, opacities and visibility from ``style`` (call after changing it)."""
        if style is not None:
            self.style = style
        for i, part in enumerate(self.parts):
            rgb = self.style.color(part.psm)
            self._colors[i] = (*rgb, self.style.opacity.get(part.name, 0.5))
            self._visible[i] = 1.0 if self.style.visible(part.psm, part.name) else 0.0
        for prog in self.programs:
            prog["u_color"].write(self._colors.tobytes())
            prog["u_ambient"].value = self.style.ambient
            prog["u_rim"].value = self.style.rim
            prog["u_specular"].value = self.style.specular

    # -- coverage --------------------------------------------------------------------------------------
    def coverage(
        self, eye: int, c_T_parts: Array, visible: NDArray[np.bool_] | None = None
    ) -> list[tuple[int, int, int, int]]:
        """Rectangles (x0, y0, w, h), one per band of 64 rows, that cover the visible parts in ``eye``."""
        vis = self._visible[: len(self.parts)] > 0.5 if visible is None else visible
        return self.tiles.rects([eye], np.asarray(c_T_parts, np.float64)[None], vis[None])[0]

    def _fbo(self, w: int, h: int) -> tuple[Any, Any]:
        b = self.bucket_px
        key = (-(-w // b) * b, -(-h // b) * b)
        if key in self._fbos:
            self._fbos.move_to_end(key)
            ms, res, _ = self._fbos[key]
            return ms, res
        ctx = self.ctx
        color = ctx.renderbuffer(key, 4)
        if self.samples:
            resolve = ctx.framebuffer(color_attachments=[color])
            ms_color = ctx.renderbuffer(key, 4, samples=self.samples)
            depth = ctx.depth_renderbuffer(key, samples=self.samples)
            ms = ctx.framebuffer(color_attachments=[ms_color], depth_attachment=depth)
            owned: tuple[Any, ...] = (color, resolve, ms_color, depth, ms)
        else:
            depth = ctx.depth_renderbuffer(key)
            ms = resolve = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
            owned = (color, depth, ms)
        self._fbos[key] = (ms, resolve, owned)
        while len(self._fbos) > 6:  # ROI sizes change slowly: a few buckets serve a whole session
            _, (_, _, old) = self._fbos.popitem(last=False)
            for o in old:
                o.release()
        return ms, resolve

    # -- per frame -------------------------------------------------------------------------------------
    def render(self, eye: int, c_T_parts: ArrayLike, full_frame: bool = False) -> GhostLayer:
        """The ghost layer of ``eye`` for the parts at ``c_T_parts`` (P, 4, 4), camera frame.

        A part whose pose is not finite is hidden (never drawn somewhere wrong).
        ``full_frame=True`` rasterises and reads back the whole image (for comparisons).
        Same as :meth:`submit` then :meth:`collect`.
        """
        self.submit(eye, c_T_parts, full_frame)
        return self.collect(eye)

    def prepare(self, c_T_parts: list[ArrayLike], eyes: list[int] | None = None, full_frame: bool = False) -> None:
        """Poses (P, 4, 4) per eye (``eyes``, all by default) and what each eye's ghosts cover, for
        the next :meth:`submit` of each; one pass for all eyes (cheaper than one pass each)."""
        eyes = list(range(len(self.eyes))) if eyes is None else list(eyes)
        n = len(self.parts)
        Ts = []
        for T in c_T_parts:
            T = np.asarray(T, dtype=np.float64)
            if T.shape != (n, 4, 4):
                raise DvstearError(f"expected {n} part poses (P, 4, 4), got shape {T.shape}")
            Ts.append(T)
        if len(Ts) != len(eyes):
            raise DvstearError(f"{len(Ts)} pose sets for {len(eyes)} eyes")
        T_all = np.stack(Ts)
        finite = np.isfinite(T_all).all(axis=(2, 3))  # a part whose pose is not finite is hidden
        T_all = np.where(finite[..., None, None], T_all, 0.0)
        vis = (self._visible[:n] > 0.5) & finite
        if full_frame:
            rects = [
                [(0, 0, self.eyes[eye].camera.width, self.eyes[eye].camera.height)] if vis[i].any() else []
                for i, eye in enumerate(eyes)
            ]
        else:
            rects = self.tiles.rects(eyes, T_all, vis)
        for i, eye in enumerate(eyes):
            self.eyes[eye].plan = (T_all[i], vis[i], rects[i], full_frame)

    def submit(self, eye: int, c_T_parts: ArrayLike | None = None, full_frame: bool = False) -> None:
        """Start drawing the ghosts of ``eye`` (see :meth:`render`) without waiting for the result.

        ``c_T_parts`` as for :meth:`render`, or None for the poses given to :meth:`prepare`. The GL
        driver rasterises while the caller does other work (on llvmpipe, on its own threads);
        :meth:`collect` waits for it and returns the layer.
        """
        if c_T_parts is not None:
            self.prepare([c_T_parts], [eye], full_frame)
        e = self.eyes[eye]
        if e.plan is None:
            raise DvstearError(f"no poses prepared for eye {eye}")
        T, vis, rects, full_frame = e.plan
        e.plan = None
        e.pending = None
        n = len(self.parts)
        if not rects:
            e.pending = _Pending([], (0, 0, 0, 0), None, (0, 0))
            return
        x0 = min(r[0] for r in rects)
        y0 = min(r[1] for r in rects)
        w = max(r[0] + r[2] for r in rects) - x0
        h = max(r[1] + r[3] for r in rects) - y0
        s = self.layer_scale
        if s > 1 and (x0 % s or y0 % s or w % s or h % s):
            raise DvstearError("internal: ghost tiles not aligned to the layer scale")
        self._mats[:n] = T.transpose(0, 2, 1)  # column-major for GL
        self._u_pose[eye].write(self._mats.tobytes())
        self._frame_visible[:n] = vis
        self._u_visible[eye].write(self._frame_visible.tobytes())
        if self.samples:
            fbo, origin = self._begin_roi(eye, x0, y0, w, h)
        else:
            fbo, origin = self._begin_persistent(eye, rects, clear=full_frame)
        self._draw(eye)
        if self.samples:
            self.ctx.copy_framebuffer(self._roi_resolve, fbo)
            fbo = self._roi_resolve
        flush()
        e.pending = _Pending(rects, (x0, y0, w, h), fbo, origin)

    def collect(self, eye: int) -> GhostLayer:
        """The layer of the last :meth:`submit` for ``eye`` (waits for the GL driver to finish it).

        Its tiles are views into the eye's own buffers, valid until the eye's next ``submit``.
        """
        e = self.eyes[eye]
        p = e.pending
        if p is None:
            raise DvstearError(f"nothing submitted for eye {eye}")
        e.pending = None
        if not p.rects:
            return GhostLayer((0, 0, 0, 0), [])
        s, a = self.layer_scale, self.apron
        tiles = []
        pos = 0
        ox, oy = p.origin
        for rx, ry, rw, rh in p.rects:
            tw, th = rw // s + 2 * a, rh // s + 2 * a  # with the apron
            size = tw * th * 4
            buf = e.rgba[pos : pos + size]
            p.fbo.read_into(buf, viewport=((rx - ox) // s, (ry - oy) // s, tw, th), components=4, alignment=1)
            tiles.append((rx, ry, buf.reshape(th, tw, 4)))
            pos += size
        return GhostLayer(p.roi, tiles, s, a, packed=e.rgba[:pos])

    def _begin_persistent(
        self, eye: int, rects: list[tuple[int, int, int, int]], clear: bool = False
    ) -> tuple[Any, tuple[int, int]]:
        """Without multisampling: the eye's own whole-image target, never cleared whole per frame.

        llvmpipe clears by writing every 64x64 bin of a framebuffer, even bins no triangle touches
        (about 1 ms per 1080p eye, as much as drawing the ghosts); a bin with nothing to do costs
        nothing. So only the tiles about to be read are reset, by a plain upload of "no ghost"
        (memcpy speed), and the depth buffer is not cleared at all: each frame draws in its own
        window-depth range, nearer than every earlier frame's (``u_depth``), so stale depth never
        hides a new fragment; every ``DEPTH_EPOCHS`` frames the whole target is cleared once.
        """
        s = self.layer_scale
        e = self.eyes[eye]
        a = self.apron
        if e.target is None:
            cw, ch = e.camera.width // s + 2 * a, e.camera.height // s + 2 * a
            color = self.ctx.texture((cw, ch), 4)
            depth = self.ctx.depth_renderbuffer((cw, ch))
            e.target = (color, depth, self.ctx.framebuffer(color_attachments=[color], depth_attachment=depth))
            e.epoch = 0
        color, _, fbo = e.target
        fbo.use()
        fbo.viewport = (0, 0, color.width, color.height)
        if clear or e.epoch == 0:
            fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
            e.epoch = 0
        else:
            blank = self._blank
            for rx, ry, rw, rh in rects:
                tw, th = rw // s + 2 * a, rh // s + 2 * a  # with the apron
                if blank.size < tw * th * 4:
                    blank = self._blank = np.tile(np.array([0, 0, 0, 255], np.uint8), tw * th)
                color.write(blank[: tw * th * 4], viewport=(rx // s, ry // s, tw, th), alignment=1)
        k = e.epoch
        self._u_depth[eye].value = (1.0 - (k + 1) / DEPTH_EPOCHS, 1.0 - k / DEPTH_EPOCHS)
        e.epoch = (k + 1) % DEPTH_EPOCHS
        self._u_roi[eye].value = self._roi_uniform(0, 0, e.camera.width, e.camera.height)
        return fbo, (0, 0)

    def _begin_roi(self, eye: int, x0: int, y0: int, w: int, h: int) -> tuple[Any, tuple[int, int]]:
        """With multisampling: a region-of-interest target from a few size buckets, cleared whole
        (a multisampled buffer cannot be reset by upload, and its resolve must stay small)."""
        s, a = self.layer_scale, self.apron
        fbo, resolve = self._fbo(w // s + 2 * a, h // s + 2 * a)
        self._roi_resolve = resolve
        fbo.use()
        # the shader maps the ROI (and apron) to NDC; the viewport sets its resolution
        fbo.viewport = (0, 0, w // s + 2 * a, h // s + 2 * a)
        fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        self._u_depth[eye].value = (0.0, 1.0)
        self._u_roi[eye].value = self._roi_uniform(x0, y0, w, h)
        return fbo, (x0, y0)

    def _roi_uniform(self, x0: int, y0: int, w: int, h: int) -> tuple[float, float, float, float]:
        """The shader's ROI for a target whose layer pixel ``apron + j`` is image pixel ``x0 + 2j``
        at half resolution (the grid :func:`upsample_layer` expects, rather than the centre of
        pixels 2j and 2j + 1), with the apron all round."""
        margin = 0.5 * (self.layer_scale - 1) + self.apron * self.layer_scale
        grow = 2 * self.apron * self.layer_scale
        return (x0 - margin, y0 - margin, w + grow, h + grow)

    def _draw(self, eye: int) -> None:
        ctx = self.ctx
        ctx.enable(self._mgl.DEPTH_TEST)
        ctx.depth_func = "<"
        ctx.disable(self._mgl.BLEND)
        ctx.enable_direct(GL_CLIP_DISTANCE0)
        ctx.enable_direct(GL_CLIP_DISTANCE0 + 1)
        if self.cull_back_faces:
            # meshes wind counter-clockwise seen from outside; image rows run upwards in the
            # framebuffer (see ghost.vert), which mirrors the winding: outside faces are clockwise
            ctx.enable(self._mgl.CULL_FACE)
            ctx.front_face = "cw"
            ctx.cull_face = "back"
        else:
            ctx.disable(self._mgl.CULL_FACE)
        self._vaos[eye].render()
        ctx.disable_direct(GL_CLIP_DISTANCE0)
        ctx.disable_direct(GL_CLIP_DISTANCE0 + 1)

    def release(self) -> None:
        for _, _, owned in self._fbos.values():
            for o in owned:
                o.release()
        self._fbos.clear()
        for e in self.eyes:
            if e.target is not None:
                for o in e.target:
                    o.release()
                e.target = None
        for vao in self._vaos:
            vao.release()
        self._vbo.release()
        self._ibo.release()
        for prog in self.programs:
            prog.release()
