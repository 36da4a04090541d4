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

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.camera.model import CameraModel
from dvstear.errors import DvstearError
from dvstear.render import native
from dvstear.render.gl import RenderError, flush, load_shader, shared_context
from dvstear.render.meshes import Mesh

Array = NDArray[np.float64]
U8 = NDArray[np.uint8]

__all__ = [
    "GhostLayer",
    "GhostPart",
    "GhostRenderer",
    "GhostStyle",
    "composite_layer",
    "composite_scratch",
    "project_capped",
    "upsample_layer",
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


@dataclass
class GhostLayer:
    """The ghosts of one eye, as tiles: ``(x0, y0, rgba)`` with ``rgba`` an (h, w, 4) uint8 view of
    premultiplied colour and, in alpha, how much of the video to keep (255 = all of it).

    ``roi`` (x0, y0, w, h) bounds the tiles. With ``scale`` 2 the tiles hold the layer at half the
    image's resolution (``x0, y0`` stay in image pixels) with an ``apron`` of one layer pixel all
    round (tile pixel a + j is image pixel x0 + 2j), and compositing upsamples them
    (:func:`upsample_layer`); the apron holds the neighbours the upsampling needs at tile edges, so
    ghosts crossing from one band of tiles into the next show no seam.
    The views are into the renderer's buffers, valid until its next ``render`` of the same eye.
    """

    roi: tuple[int, int, int, int]
    tiles: list[tuple[int, int, U8]]
    scale: int = 1
    #: layer pixels of margin round each tile (at half resolution: the upsampling's neighbours)
    apron: int = 0
    #: all tiles' pixels one after another (the buffer the tiles are views of), when they are so
    packed: U8 | None = None

    @property
    def empty(self) -> bool:
        return not self.tiles

    @property
    def area_px(self) -> int:
        """Image pixels the tiles cover."""
        a2 = 2 * self.apron
        return sum((t[2].shape[0] - a2) * (t[2].shape[1] - a2) for t in self.tiles) * self.scale**2

    def opacity(self, width: int, height: int) -> NDArray[np.float32]:
        """Opacity (0..1) over a whole image of ``width`` x ``height`` (for tests and analysis)."""
        out = np.zeros((height, width), np.float32)
        for x0, y0, rgba in self.tiles:
            if self.scale != 1:
                rgba = upsample_layer(rgba, apron=self.apron)
            keep = rgba[..., 3]
            h, w = keep.shape[:2]
            out[y0 : y0 + h, x0 : x0 + w] = 1.0 - keep / 255.0
        return out


def _distortion_shift(x: Array, y: Array, D: Array, r2_max: ArrayLike) -> tuple[Array, Array]:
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


def _pixels(x: Array, y: Array, K: Array, D: Array, r2_max: ArrayLike) -> Array:
    """Pixels (..., 2) of normalised coordinates through the shader's lens model; ``K`` holds
    fx fy cx cy skew in its last axis (leading axes broadcast, as for :func:`_distortion_shift`)."""
    sx, sy = _distortion_shift(x, y, D, r2_max)
    x, y = x + sx, y + sy
    fx, fy, cx, cy, skew = np.moveaxis(np.asarray(K, dtype=np.float64), -1, 0)
    return np.stack([fx * x + skew * y + cx, fy * y + cy], axis=-1)


def project_capped(camera: CameraModel, p_c: Array, r2_max: float) -> Array:
    """Pixels of camera-frame points (N, 3) exactly as the ghost shader computes them (z > 0)."""
    K = camera.K
    z = p_c[:, 2]
    return _pixels(
        p_c[:, 0] / z, p_c[:, 1] / z, np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]]), camera.D, r2_max
    )


# 24 edges of an octagonal prism (corners 0-7 one end, 8-15 the other, in order round the axis)
_EDGES = np.array(
    [(k, (k + 1) % 8) for k in range(8)] + [(8 + k, 8 + (k + 1) % 8) for k in range(8)] + [(k, 8 + k) for k in range(8)]
)
EDGE_STEP_M = 0.01  # coverage samples the parts' bounding-prism edges every 10 mm (2 to 12 points an edge):
EDGE_SAMPLES_MAX = 12  # the lens bends an edge between samples by well under the padding
CELL_PX = 8  # coverage is estimated on a grid of 8 px cells...
BAND_PX = 64  # ...and read back and composited in bands of 64 rows (llvmpipe's tile height),
GAP_PX = 48  # split where a band has this much uncovered width
WRIST_PARTS = frozenset({"body", "jaw_left", "jaw_right"})  # hulled together in coverage
DEPTH_EPOCHS = 64  # frames per whole clear of a persistent target (each gets 1/64 of the depth range)
GL_CLIP_DISTANCE0 = 0x3000


def _bounding_prism(points: ArrayLike) -> Array:
    """Corners (16, 3) of an octagonal prism that contains ``points``: along their longest extent,
    its cross-section the octagon of eight support lines 45 degrees apart.

    Much tighter round a cylinder (the shaft) than the bounding box, whose diagonal seen end-on is
    41 % wider than the cylinder; the octagon's is 8 % wider.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lo, hi = p.min(axis=0), p.max(axis=0)
    axis = int(np.argmax(hi - lo))
    u_ax, v_ax = [i for i in range(3) if i != axis]
    ang = np.arange(8) * (np.pi / 4)
    normals = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (8, 2) in the (u, v) plane
    support = (p[:, [u_ax, v_ax]] @ normals.T).max(axis=0)  # (8,)
    # corner k: where support lines k and k + 1 meet
    corners_uv = np.stack(
        [np.linalg.solve(np.stack([normals[k], normals[(k + 1) % 8]]), support[[k, (k + 1) % 8]]) for k in range(8)]
    )
    out = np.zeros((16, 3))
    for end, z in enumerate((lo[axis], hi[axis])):
        out[8 * end : 8 * end + 8, u_ax] = corners_uv[:, 0]
        out[8 * end : 8 * end + 8, v_ax] = corners_uv[:, 1]
        out[8 * end : 8 * end + 8, axis] = z
    return out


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
        data, tris, corners = [], [], []
        offset = 0
        for i, part in enumerate(self.parts):
            m = part.mesh
            data.append(np.hstack([m.positions, m.normals, np.full((len(m.positions), 1), i, np.float32)]))
            tris.append(m.triangles + offset)
            offset += len(m.positions)
            corners.append(_bounding_prism(m.positions))
        self._corners = np.stack(corners)  # (P, 16, 3) corners of each part's bounding prism
        self._init_edge_samples()
        self._cam_params = np.array(
            [
                [e.camera.K[0, 0], e.camera.K[1, 1], e.camera.K[0, 2], e.camera.K[1, 2], e.camera.K[0, 1]]
                + list(np.frombuffer(e.dist, np.float32).astype(np.float64))
                + [e.r2_max, e.camera.width, e.camera.height]
                for e in self.eyes
            ]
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
        # coverage grid of all eyes, stacked: per eye whole bands of cells, at least two spare rows
        # below the image (cleared after drawing the hulls but the first, so that dilating one
        # eye's grid never reaches the next), rows padded to whole uint64 words
        per_band = BAND_PX // CELL_PX
        self._cells_w = max(-(-c.width // CELL_PX) for c in cameras)
        self._cells_h = [-(-c.height // CELL_PX) for c in cameras]
        bands = max(-(-(h + 2) // per_band) for h in self._cells_h)
        self._cells = np.zeros((len(cameras), bands * per_band, -(-self._cells_w // 8) * 8), np.uint8)
        self._band_cols = np.zeros((len(cameras) * bands, self._cells.shape[2]), np.uint8)
        self._runs = np.zeros((len(self._band_cols), self._cells_w + 2), np.int8)
        self._kernel = np.ones((3, 3), np.uint8)
        self._gap_kernel = np.ones((1, GAP_PX // CELL_PX + 1), np.uint8)
        self._fbos: OrderedDict[tuple[int, int], tuple[Any, Any, tuple[Any, ...]]] = OrderedDict()
        self._visible = np.zeros(MAX_PARTS, dtype="f4")
        self._frame_visible = np.zeros(MAX_PARTS, dtype="f4")
        self._blank = np.zeros(0, np.uint8)
        self._roi_resolve: Any = None
        self._colors = np.zeros((MAX_PARTS, 4), dtype="f4")
        self._mats = np.zeros((MAX_PARTS, 4, 4), dtype="f4")
        self.apply_style()

    def _init_edge_samples(self) -> None:
        """Where coverage samples the parts' bounding prisms: edges (as corner rows of all parts) and
        points along them, more points on longer edges, grouped by part."""
        P, nc = self._corners.shape[:2]
        self._edge_part = np.repeat(np.arange(P), len(_EDGES))
        self._edge_a = (self._edge_part * nc + np.tile(_EDGES[:, 0], P)).astype(np.intp)
        self._edge_b = (self._edge_part * nc + np.tile(_EDGES[:, 1], P)).astype(np.intp)
        c = self._corners.reshape(-1, 3)
        lengths = np.linalg.norm(c[self._edge_b] - c[self._edge_a], axis=1)
        counts = np.clip(np.ceil(lengths / EDGE_STEP_M).astype(int) + 1, 2, EDGE_SAMPLES_MAX)
        self._sample_edge = np.repeat(np.arange(len(counts)), counts)
        self._sample_t = np.concatenate([np.linspace(0.0, 1.0, n) for n in counts])
        self._sample_part = self._edge_part[self._sample_edge]
        starts = np.searchsorted(self._sample_part, np.arange(P + 1))
        # one convex hull per group of parts: each part alone, but an instrument's wrist (clevis and
        # jaws: small, adjacent) as one (its hull is hardly bigger than theirs, and costs a third)
        groups: list[list[int]] = []
        for k, part in enumerate(self.parts):
            prev = self.parts[k - 1] if k else None
            if prev is not None and part.name in WRIST_PARTS and prev.name in WRIST_PARTS and prev.psm == part.psm:
                groups[-1].append(k)
            else:
                groups.append([k])
        self._hull_starts = np.array([starts[g[0]] for g in groups] + [starts[-1]], dtype=np.intp)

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
    def _outline(
        self, eyes: list[int], c_T_parts: Array, visible: NDArray[np.bool_]
    ) -> tuple[Array, NDArray[np.bool_]]:
        """Pixels (E, S, 2) of points along the edges of every part's bounding prism in each of ``eyes``
        (``c_T_parts`` (E, P, 4, 4)), and which are valid (visible part, in front of the near plane);
        :attr:`_sample_part` says whose they are.

        Edges are clipped to the near plane before sampling; the convex hull of a part's samples
        covers its image (the lens bends edges between samples by much less than the padding).
        """
        R, t = c_T_parts[..., :3, :3], c_T_parts[..., :3, 3]
        ends = np.einsum("epij,pkj->epki", R, self._corners) + t[:, :, None, :]  # (E, P, 16, 3)
        ends = ends.reshape(len(eyes), -1, 3)
        a, b = ends[:, self._edge_a], ends[:, self._edge_b]  # (E, edges, 3): all parts' prism edges
        near = self.near_m
        za, zb = a[..., 2], b[..., 2]
        keep = ((za > near) | (zb > near)) & visible[:, self._edge_part]
        se = self._sample_edge
        # (edges wholly behind the near plane give NaN samples here; ``keep`` marks them invalid)
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = np.where(za < near, (near - za) / (zb - za), 0.0)
            tb = np.where(zb < near, (near - za) / (zb - za), 1.0)
            ts = ta[:, se] + (tb - ta)[:, se] * self._sample_t
            pts = a[:, se] + ts[..., None] * (b - a)[:, se]  # (E, S, 3)
            z = np.maximum(pts[..., 2], near)
            x, y = pts[..., 0] / z, pts[..., 1] / z
        cam = self._cam_params[eyes]  # (E, 16): fx fy cx cy skew, 8 lens terms, r2_max, width, height
        return _pixels(x, y, cam[:, None, 0:5], cam[:, None, 5:13], cam[:, 13:14]), keep[:, se]

    def coverage(
        self, eye: int, c_T_parts: Array, visible: NDArray[np.bool_] | None = None
    ) -> list[tuple[int, int, int, int]]:
        """Rectangles (x0, y0, w, h), one per band of 64 rows, that cover the visible parts in ``eye``."""
        vis = self._visible[: len(self.parts)] > 0.5 if visible is None else visible
        return self._coverage([eye], np.asarray(c_T_parts, np.float64)[None], vis[None])[0]

    def _coverage(
        self, eyes: list[int], c_T_parts: Array, visible: NDArray[np.bool_]
    ) -> list[list[tuple[int, int, int, int]]]:
        """:meth:`coverage` of several eyes at once (one projection for all: the cost is per call)."""
        pad = self.pad_px
        cells = self._cells
        cells[...] = 0
        if visible.any():
            uv, valid = self._outline(eyes, c_T_parts, visible)
            sizes = self._cam_params[eyes, 14:16][:, None, :]  # (E, 1, 2) width, height
            with np.errstate(invalid="ignore"):
                valid &= np.isfinite(uv).all(axis=-1)
                # in the image (plus padding)? then drawn into the cell grid as each part's convex hull
                inside = valid & (uv >= -pad).all(axis=-1) & (uv <= sizes + pad).all(axis=-1)
            uv[~valid] = 0.0
            cell_uv = np.clip(uv * (1.0 / CELL_PX), -1e5, 1e5).astype(np.int32)
            starts = self._hull_starts
            seen = np.logical_or.reduceat(inside, starts[:-1], axis=1)  # (E, groups)
            for i, eye in enumerate(eyes):
                for g in np.flatnonzero(seen[i]).tolist():
                    lo, hi = starts[g], starts[g + 1]
                    cv2.fillConvexPoly(cells[eye], cv2.convexHull(cell_uv[i, lo:hi][valid[i, lo:hi]]), 1)
                cells[eye, self._cells_h[eye] + 1 :] = 0
        rects = self._bands()
        return [rects[eye] for eye in eyes]

    def _bands(self) -> list[list[tuple[int, int, int, int]]]:
        """The rectangles of :meth:`coverage` of every eye from the cell grid (all eyes at once)."""
        cells = self._cells
        pad = self.pad_px
        n_eyes, rows, width = cells.shape
        flat = cells.reshape(n_eyes * rows, width)
        # one cell of margin all round: the hull was drawn at cell resolution, plus the padding
        cv2.dilate(flat, self._kernel, dst=flat)
        per_band = BAND_PX // CELL_PX
        bands = rows // per_band
        cols = self._band_cols
        # columns covered anywhere in each band of 64 rows: OR over the band's rows, eight cells
        # at a time (rows viewed as uint64), closed over gaps narrower than GAP_PX so that one
        # instrument gives one rectangle per band
        words = cells.view(np.uint64).reshape(n_eyes * bands, per_band, -1)
        np.bitwise_or.reduce(words, axis=1, out=cols.view(np.uint64))
        closed = cv2.morphologyEx(cols, cv2.MORPH_CLOSE, self._gap_kernel)
        runs = self._runs  # zero columns either side, so that every run has a start and an end
        runs[:, 1:-1] = closed[:, : self._cells_w]
        edges = np.diff(runs, axis=1)
        sb, sc = np.nonzero(edges > 0)
        _, ec = np.nonzero(edges < 0)
        out: list[list[tuple[int, int, int, int]]] = [[] for _ in range(n_eyes)]
        sizes = [(e.camera.width, e.camera.height) for e in self.eyes]
        for row, c0, c1 in zip(sb.tolist(), sc.tolist(), ec.tolist(), strict=True):
            eye, band = divmod(row, bands)
            w, h = sizes[eye]
            x0 = max(c0 * CELL_PX - pad, 0)  # CELL_PX and pad are even: rects align to the layer scale
            x1 = min(c1 * CELL_PX + pad, w)
            y0 = band * BAND_PX
            y1 = min(y0 + BAND_PX, h)
            if x1 > x0 and y1 > y0:
                out[eye].append((x0, y0, x1 - x0, y1 - y0))
        return out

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
            rects = self._coverage(eyes, T_all, vis)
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


class _Scratch:
    """Preallocated per-thread buffers for :func:`composite_layer`."""

    def __init__(self, size: int) -> None:
        self.keep = np.empty(size, np.uint8)
        self.rgb = np.empty(size, np.uint8)
        self.keep1 = np.empty(size // 3 + 1, np.uint8)
        self.up = np.empty(size // 3 * 4 + 4, np.uint8)


def composite_layer(frame: U8, layer: GhostLayer, scratch: _Scratch | None = None) -> U8:
    """``frame = frame * keep + premultiplied`` on the layer's tiles, in place; returns ``frame``.

    ``scratch`` (from :func:`composite_scratch`) avoids allocations per call. Uses the compiled
    kernel (:mod:`dvstear.render.native`) where it is built, else OpenCV (same results).
    """
    if layer.empty:
        return frame
    if layer.packed is not None and native.available():
        a, s = layer.apron, layer.scale
        tiles = np.array(
            [(x0, y0, t.shape[1] - 2 * a, t.shape[0] - 2 * a) for x0, y0, t in layer.tiles], dtype=np.int32
        )
        if native.composite_tiles(frame, layer.packed, tiles, s):
            return frame
    for x0, y0, rgba in layer.tiles:
        if layer.scale != 1:
            th, tw = rgba.shape[:2]
            n4 = th * tw * 16
            if scratch is None or scratch.up.size < n4:
                scratch = _Scratch(n4)
            rgba = upsample_layer(rgba, scratch.up[:n4].reshape(th * 2, tw * 2, 4), layer.apron)
        h, w = rgba.shape[:2]
        n = h * w * 3
        if scratch is None or scratch.keep.size < n:
            scratch = _Scratch(n)
        keep = scratch.keep[:n].reshape(h, w, 3)
        rgb = scratch.rgb[:n].reshape(h, w, 3)
        view = frame[y0 : y0 + h, x0 : x0 + w]
        # split the tile (three cheap passes; cv2.mixChannels does it in one, three times slower)
        cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB, dst=rgb)
        cv2.extractChannel(rgba, 3, dst=scratch.keep1[: h * w].reshape(h, w))
        cv2.merge([scratch.keep1[: h * w].reshape(h, w)] * 3, dst=keep)
        cv2.multiply(view, keep, dst=view, scale=1.0 / 255.0)
        cv2.add(view, rgb, dst=view)
    return frame


def upsample_layer(rgba: U8, dst: U8 | None = None, apron: int = 0) -> U8:
    """A half-resolution layer tile at full resolution: layer pixel j becomes pixel 2j, pixels in between
    interpolated (OpenCV's ``pyrUp``: a little smoother than bilinear and 40 % faster here).

    ``dst`` (twice the tile's size) receives the result; the view returned leaves out the
    ``apron`` (layer pixels round the tile, there only as neighbours for the interpolation).
    """
    h, w = rgba.shape[:2]
    if dst is None:
        dst = np.empty((2 * h, 2 * w, rgba.shape[2]), np.uint8)
    cv2.pyrUp(rgba, dst=dst, dstsize=(2 * w, 2 * h))
    a = 2 * apron
    return dst[a : 2 * h - a, a : 2 * w - a]


def composite_scratch(width: int, height: int) -> _Scratch:
    """Buffers for :func:`composite_layer` on images up to ``width`` x ``height``."""
    return _Scratch(width * height * 3)
