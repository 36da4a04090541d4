"""The twin's endoscope images: the task, its markers and the instruments, rendered headless.

What a real endoscope delivers: distorted by the eye's lens, vignetted, noisy; marker corners
detected in these images land where the true camera model projects them. Two renderers
(``EndoscopeConfig.renderer``):

* ``fast`` (the default): every vertex projected through the lens model in the vertex shader
  (``lit_lens.vert``, the ghost renderer's lens code), straight into an image of the output size;
  the meshes tessellated so that edges bend as the lens bends them; no multisampling (the markers'
  edges are texture edges, filtered by the texture's mipmaps, so they stay sub-pixel accurate);
  vignetting in the fragment shader; the static scene (table, task, markers, wire) drawn once per
  endoscope pose and reused while the ECM is still, the instruments drawn over it;
* ``canvas``: an ideal pinhole image (multisampled) on a canvas large enough for the whole field
  of view, warped through the lens with ``cv2.remap`` and vignetted on the CPU. The first renderer,
  kept for comparison (``dvstear bench sim`` measures both).
"""

from __future__ import annotations

import functools
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dvstear.camera.model import CameraModel
from dvstear.geometry.transforms import invert, transform_points
from dvstear.render.instrument import instrument_meshes
from dvstear.render.meshes import Mesh, box, cylinder, quad, sphere, torus, tube
from dvstear.render.scene import SceneRenderer
from dvstear.sim.twin import DVRKTwin
from dvstear.tasks.definition import Marker, Primitive

Array = NDArray[np.float64]
U8 = NDArray[np.uint8]

__all__ = ["EndoscopeRenderer", "checkerboard_texture", "marker_texture"]

NEAR_M, FAR_M = 0.004, 1.5
MARKER_MARGIN = 1.0 / 3.0  # white quiet zone around a marker, as a fraction of its side


@functools.lru_cache(maxsize=8)
def _undistort_grid(K: tuple[float, ...], D: tuple[float, ...], width: int, height: int) -> NDArray[np.float64]:
    """Normalised undistorted coordinates (H, W, 2) of every pixel of the distorted image."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)
    xy = cv2.undistortPoints(pts, np.array(K).reshape(3, 3), np.array(D), R=None, P=None, criteria=crit)
    return xy.reshape(height, width, 2)


class _Eye:
    """One camera: canvas intrinsics, the remap tables into the distorted image, noise."""

    def __init__(
        self, camera: CameraModel, ctx: Any, samples: int, noise_sigma: float, vignetting: float, seed: int
    ) -> None:
        self.camera = camera
        xy = _undistort_grid(tuple(camera.K.ravel()), tuple(camera.D), camera.width, camera.height)
        f = 0.5 * (camera.fx + camera.fy)
        lo, hi = xy.reshape(-1, 2).min(axis=0), xy.reshape(-1, 2).max(axis=0)
        pad = 3.0
        width = int(np.ceil((hi[0] - lo[0]) * f + 2 * pad))
        height = int(np.ceil((hi[1] - lo[1]) * f + 2 * pad))
        self.K_canvas = np.array([[f, 0.0, pad - lo[0] * f], [0.0, f, pad - lo[1] * f], [0.0, 0.0, 1.0]])
        map_x = (xy[..., 0] * f + self.K_canvas[0, 2]).astype(np.float32)
        map_y = (xy[..., 1] * f + self.K_canvas[1, 2]).astype(np.float32)
        self.map1, self.map2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
        self.scene = SceneRenderer(width, height, samples=samples, ctx=ctx)
        # Vignetting: brightness falls off towards the corners, as with an endoscope's optics.
        r = np.hypot(xy[..., 0] / max(abs(lo[0]), hi[0]), xy[..., 1] / max(abs(lo[0]), hi[0]))
        gain = 1.0 - vignetting * np.clip(r, 0.0, 1.0) ** 2.2
        self.gain = np.repeat((gain * 255.0).astype(np.uint8)[..., None], 3, axis=2)
        # A bank of noise frames (positive and negative parts) drawn once: fast and deterministic.
        rng = np.random.default_rng(seed)
        self.noise = []
        for _ in range(4):
            n = rng.normal(0.0, noise_sigma, size=(camera.height, camera.width, 3))
            self.noise.append((np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)))

    def finish(self, canvas: U8, frame_index: int) -> U8:
        img = cv2.remap(canvas, self.map1, self.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        img = cv2.multiply(img, self.gain, scale=1.0 / 255.0)
        pos, neg = self.noise[frame_index % len(self.noise)]
        shift = (frame_index * 7919) % 97
        if shift:
            pos, neg = np.roll(pos, shift, axis=1), np.roll(neg, -shift, axis=0)
        return cv2.subtract(cv2.add(img, pos), neg)


def marker_texture(dictionary: Any, marker_id: int, cell_px: int = 32) -> U8:
    """RGB texture of a marker with a white quiet zone (MARKER_MARGIN of its side on each side)."""
    bits = dictionary.markerSize + 2
    side = bits * cell_px
    img = cv2.aruco.generateImageMarker(dictionary, int(marker_id), side, borderBits=1)
    margin = round(MARKER_MARGIN * side)
    img = cv2.copyMakeBorder(img, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)
    return np.ascontiguousarray(np.repeat(img[..., None], 3, axis=2))


def checkerboard_texture(columns: int, rows: int, square_px: int = 48, margin_squares: float = 1.0) -> U8:
    """RGB image of a checkerboard with (columns x rows) inner corners, white margin around it."""
    sq_x, sq_y = columns + 1, rows + 1
    board = ((np.add.outer(np.arange(sq_y), np.arange(sq_x)) % 2) * 255).astype(np.uint8)
    board = 255 - board  # black top-left square, like OpenCV's pattern
    img = cv2.resize(board, (sq_x * square_px, sq_y * square_px), interpolation=cv2.INTER_NEAREST)
    m = round(margin_squares * square_px)
    img = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
    return np.ascontiguousarray(np.repeat(img[..., None], 3, axis=2))


def _marker_pose(marker: Marker) -> Array:
    c = marker.corners_s
    x = c[1] - c[0]
    x /= np.linalg.norm(x)
    y = c[0] - c[3]
    y -= (y @ x) * x
    y /= np.linalg.norm(y)
    out = np.eye(4)
    out[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    out[:3, 3] = c.mean(axis=0) + 2e-5 * np.cross(x, y)  # a hair above its block (no z-fighting)
    return out


def _primitive_mesh(p: Primitive) -> Mesh:
    if p.shape == "box":
        return box(p.params["size"])
    if p.shape == "cylinder":
        return cylinder(p.params["radius"], p.params["length"], segments=28)
    if p.shape == "sphere":
        return sphere(p.params["radius"])
    if p.shape == "torus":
        return torus(p.params["major_radius"], p.params["minor_radius"])
    return tube(p.params["points"], p.params["radius"])


def _table_texture(seed: int = 7) -> U8:
    rng = np.random.default_rng(seed)
    small = rng.normal(0.0, 1.0, (64, 64)).astype(np.float32)
    fine = cv2.resize(small, (512, 512), interpolation=cv2.INTER_CUBIC) * 0.5 + rng.normal(
        0.0, 0.35, (512, 512)
    ).astype(np.float32)
    base = np.array([52, 96, 78], dtype=np.float32)  # surgical-drape green
    img = base[None, None, :] * (1.0 + 0.12 * fine[..., None])
    return np.clip(img, 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=8)
def _noise_bank(width: int, height: int, sigma: float, seed: int) -> tuple[U8, U8]:
    """The sensor noise's bank (positive and negative parts, read-only): the same for every renderer
    of a size, level and seed, so kept per process (a twin's sessions each open a renderer)."""
    n = np.random.default_rng(seed).normal(0.0, sigma, size=(height, width, 3))
    pos, neg = np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)
    pos.flags.writeable = neg.flags.writeable = False
    return pos, neg


class _FastEye:
    """One camera drawn through its own lens (no canvas, no remap); noise from a bank, as views."""

    #: how far the noise bank's window moves between frames (px)
    SHIFT = 97

    def __init__(
        self, camera: CameraModel, ctx: Any, noise_sigma: float, vignetting: float, seed: int, samples: int = 0
    ) -> None:
        self.camera = camera
        self.scene = SceneRenderer(
            camera.width, camera.height, samples=samples, ctx=ctx, lens=camera, vignetting=vignetting
        )
        self.noise = _noise_bank(camera.width + self.SHIFT, camera.height + self.SHIFT, noise_sigma, seed)

    def finish(self, img: U8, frame_index: int) -> U8:
        """Sensor noise, in place: a window of the bank that moves from frame to frame (no copies)."""
        h, w = self.camera.height, self.camera.width
        dy, dx = (frame_index * 7919) % self.SHIFT, (frame_index * 104729) % self.SHIFT
        pos, neg = self.noise
        cv2.add(img, pos[dy : dy + h, dx : dx + w], dst=img)
        cv2.subtract(img, neg[self.SHIFT - 1 - dy : self.SHIFT - 1 - dy + h, dx : dx + w], dst=img)
        return img


#: the largest edge (m) of the fast renderer's meshes near the task, and of the table around it
_EDGE_M, _TABLE_EDGE_M = 0.003, 0.025


class EndoscopeRenderer:
    """Renders the twin's stereo endoscope images at any stamp (the truth: what the camera sees)."""

    def __init__(self, twin: DVRKTwin, ctx: Any | None = None) -> None:
        from dvstear.render.gl import shared_context

        self.twin = twin
        cfg = twin.endoscope
        self.stereo = cfg.stereo()
        self.ecm_T_lc = cfg.ecm_T_lc()
        self.ecm_T_rc = cfg.ecm_T_rc()
        self.ctx = ctx or shared_context()
        self.fast = cfg.renderer == "fast"
        cams = (self.stereo.left, self.stereo.right)
        self.eyes: list[Any]
        if self.fast:
            self.eyes = [
                _FastEye(cam, self.ctx, cfg.noise_sigma, cfg.vignetting, twin.seed * 2 + i, cfg.msaa_samples)
                for i, cam in enumerate(cams)
            ]
        else:
            self.eyes = [
                _Eye(cam, self.ctx, cfg.msaa_samples, cfg.noise_sigma, cfg.vignetting, seed=twin.seed * 2 + i)
                for i, cam in enumerate(cams)
            ]
        self._build()

    def _add(self, name: str, mesh: Mesh, edge_m: float | None = _EDGE_M, **kw: Any) -> None:
        """Add to both eyes; the fast renderer's copy tessellated to ``edge_m`` (None: as it is)."""
        if self.fast and edge_m:
            mesh = mesh.subdivided(edge_m)
        else:
            kw.pop("polygon_offset", None)
        for eye in self.eyes:
            eye.scene.add(name, mesh, **kw)

    def _view(self, eye: Any, c_T_cart: Array, background: tuple[float, ...], **kw: Any) -> U8:
        """One eye's image from ``c_T_cart`` (the fast eyes through their lens, the canvas eyes warped)."""
        if self.fast:
            img = eye.scene.render(None, c_T_cart, NEAR_M, FAR_M, background=background, **kw)
            return img
        canvas = eye.scene.render(eye.K_canvas, c_T_cart, NEAR_M, FAR_M, background=background, **kw)
        return canvas

    def _pose(self, name: str, cart_T_obj: Array) -> None:
        for eye in self.eyes:
            eye.scene.set_pose(name, cart_T_obj)

    def _build(self) -> None:
        twin = self.twin
        task = twin.task
        cart_T_s = twin.evaluation().cart_T_s
        self.cart_T_s = cart_T_s
        table = np.eye(4)
        table[2, 3] = -0.0065
        self._add(
            "table",
            quad(0.8, 0.8),
            color=(1, 1, 1),
            texture_rgb=_table_texture(),
            world_T_obj=cart_T_s @ table,
            specular=0.05,
            edge_m=_TABLE_EDGE_M,
            static=True,
            anisotropy=1.0,  # a smooth texture: anisotropic filtering would cost per pixel for nothing
            last=True,  # behind everything: what the task covers is not shaded
        )
        for p in task.geometry:
            mesh = _primitive_mesh(p)
            lo, hi = mesh.bounds
            # large faces (the base) in cells of an eighth of their size: each cell costs llvmpipe a
            # triangle set-up; their edges bend within a pixel, and what lies on them is drawn with
            # a slope-scaled depth offset
            edge = max(_EDGE_M, float(np.max(hi - lo)) / 8.0)
            self._add(
                f"task/{p.name}", mesh, color=p.color, world_T_obj=cart_T_s @ p.s_T_part, static=True, edge_m=edge
            )
        dictionary = task.aruco_dictionary_object()
        for mid, marker in twin.physical_task.markers.items():  # where they are glued, not the file's
            side = marker.size_m * (1.0 + 2.0 * MARKER_MARGIN)
            self._add(
                f"marker/{mid}",
                quad(side, side),
                color=(1, 1, 1),
                texture_rgb=marker_texture(dictionary, mid),
                world_T_obj=cart_T_s @ _marker_pose(marker),
                specular=0.1,
                edge_m=side / 8.0,
                static=True,
                polygon_offset=-4.0,  # over its block without moving (per-vertex lens: depth is approximate)
            )
        self._objects: list[str] = []
        self._held: dict[str, tuple[str, Array]] = {}
        wc = task.wire_chaser
        if wc is not None:
            self._add(
                "task/wire",
                tube(wc.wire_points_s, wc.wire_radius_m, sides=12),
                color=(0.85, 0.55, 0.30),
                world_T_obj=cart_T_s,
                specular=0.6,
                shininess=40.0,
                static=True,
            )
            colors = {"start": (0.1, 0.75, 0.2), "half_way": (0.95, 0.8, 0.1), "end": (0.85, 0.15, 0.1)}
            arc = wc.arc_length_m
            for mark, frac in wc.marks.items():
                s = frac * arc[-1]
                sel = (arc > s - 0.0015) & (arc < s + 0.0015)
                pts = np.array(
                    [wc.point_at((s - 0.0015) / arc[-1]), *wc.wire_points_s[sel], wc.point_at((s + 0.0015) / arc[-1])]
                )
                self._add(
                    f"task/mark_{mark}",
                    tube(pts, wc.wire_radius_m * 1.9),
                    color=colors.get(mark, (1, 1, 1)),
                    world_T_obj=cart_T_s,
                    static=True,
                    polygon_offset=-2.0,
                )
        if wc is not None and "ring" in twin.run.objects:
            held = twin.run.objects["ring"][0].pose  # psm_T_ring while held
            ring_T_psm = invert(held)
            stem = np.array([[0.0, 0.0, 0.002], [0.0, 0.0, held[2, 3] - wc.ring_major_radius_m * 0.9]])
            stem_ring = transform_points(ring_T_psm, stem)
            ring_mesh = Mesh.merge(
                torus(wc.ring_major_radius_m, wc.ring_minor_radius_m, segments=40, sides=12),
                tube(
                    np.array([stem_ring[0], 0.5 * (stem_ring[0] + stem_ring[1]), stem_ring[1]]), wc.ring_minor_radius_m
                ),
            )
            self._add("object/ring", ring_mesh, color=(0.8, 0.8, 0.85), specular=0.7, shininess=50.0)
            self._objects.append("ring")
        pp = task.pick_and_place
        if pp is not None:
            bead = torus(pp.bead_major_radius_m, pp.bead_minor_radius_m, segments=28, sides=10)
            palette = [(0.9, 0.2, 0.2), (0.95, 0.6, 0.1), (0.2, 0.6, 0.9), (0.3, 0.8, 0.3), (0.8, 0.3, 0.8)]
            for i, name in enumerate(sorted(k for k in twin.run.objects if k.startswith("bead"))):
                self._add(f"object/{name}", bead, color=palette[i % len(palette)], specular=0.3)
                self._objects.append(name)
        looks = {
            "shaft": {"color": (0.11, 0.11, 0.12), "specular": 0.45, "shininess": 30.0},
            "body": {"color": (0.62, 0.63, 0.66), "specular": 0.6, "shininess": 40.0},
            "jaw_left": {"color": (0.74, 0.75, 0.78), "specular": 0.6, "shininess": 40.0},
            "jaw_right": {"color": (0.70, 0.71, 0.74), "specular": 0.6, "shininess": 40.0},
        }
        for arm in twin.psm_names:
            # the fast renderer bends the shaft's and the jaws' edges per vertex: bands of 3 mm
            tool_edge = _EDGE_M if self.fast else None
            for part, mesh in instrument_meshes(twin.geometry[arm], max_edge_m=tool_edge).items():
                self._add(f"{arm}/{part}", mesh, edge_m=None, **looks[part])

    def _update(self, stamp_ns: int) -> Array:
        twin = self.twin
        for arm in twin.psm_names:
            q, jaw = twin.true_psm_joints(arm, stamp_ns)
            parts = twin.geometry[arm].part_poses(twin.true_cart_T_psm(arm, stamp_ns), q[4], q[5], max(jaw, 0.0))
            for part, pose in parts.items():
                self._pose(f"{arm}/{part}", pose)
        for obj in self._objects:
            self._pose(f"object/{obj}", self.cart_T_s @ twin.object_pose_s(obj, stamp_ns))
        for name, (arm, psm_T_obj) in self._held.items():
            self._pose(name, twin.true_cart_T_psm(arm, stamp_ns) @ psm_T_obj)
        return twin.true_cart_T_ecm(stamp_ns)

    def hold_marker(self, arm: str, dictionary: Any, marker_id: int, side_m: float, psm_T_marker: Array) -> str:
        """A flat ArUco marker of ``side_m`` (its black square) carried by ``arm``'s tool at
        ``psm_T_marker`` (the marker's frame: centred, facing +z, corners TL, TR, BR, BL at
        (-+s/2, +s/2)... as OpenCV orders them): an object in the jaws, as the paper's Table I.
        Returns the object's name (:meth:`let_go` takes it away)."""
        if arm not in self.twin.psm_names:
            raise ValueError(f"no arm {arm!r} on this twin ({self.twin.psm_names})")
        name = f"held/{arm}/{marker_id}"
        side = side_m * (1.0 + 2.0 * MARKER_MARGIN)
        self._add(
            name,
            quad(side, side),
            color=(1, 1, 1),
            texture_rgb=marker_texture(dictionary, marker_id),
            specular=0.1,
            edge_m=side / 8.0,
        )
        self._held[name] = (arm, np.asarray(psm_T_marker, dtype=np.float64))
        return name

    def let_go(self, name: str) -> None:
        """Take a held object (:meth:`hold_marker`) out of the scene."""
        self._held.pop(name, None)
        for eye in self.eyes:
            if name in eye.scene:
                eye.scene.remove(name)

    def render(self, stamp_ns: int, frame_index: int = 0) -> tuple[U8, U8]:
        """(left, right) RGB images at ``stamp_ns``."""
        cart_T_ecm = self._update(stamp_ns)
        out = []
        for eye, ecm_T_c in zip(self.eyes, (self.ecm_T_lc, self.ecm_T_rc), strict=True):
            c_T_cart = invert(cart_T_ecm @ ecm_T_c)
            img = self._view(eye, c_T_cart, (0.02, 0.02, 0.02), **({"cache": True} if self.fast else {}))
            out.append(eye.finish(img, frame_index))
        return out[0], out[1]

    def occluder_masks(self, stamp_ns: int, dilate_px: int = 3) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Where the instruments, the objects they move and the wire (it stands above the board)
        cover the image (left, right), dilated.

        Ground truth for evaluating detection: a marker corner under an instrument or behind the
        wire cannot be expected where the camera model projects it.
        """
        cart_T_ecm = self._update(stamp_ns)
        movers = [
            n for n in self.eyes[0].scene._objects if n.startswith(("PSM", "object/", "held/")) or n == "task/wire"
        ]
        masks = []
        for eye, ecm_T_c in zip(self.eyes, (self.ecm_T_lc, self.ecm_T_rc), strict=True):
            shown = [n for n in movers if eye.scene._objects[n].visible]
            img = self._view(eye, invert(cart_T_ecm @ ecm_T_c), (0, 0, 0), ambient=1.0, only=shown)
            if not self.fast:
                img = cv2.remap(img, eye.map1, eye.map2, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
            mask = (img.max(axis=2) > 0).astype(np.uint8)
            if dilate_px > 0:
                mask = cv2.dilate(mask, np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8))
            masks.append(mask.astype(bool))
        return masks[0], masks[1]

    def _stereo(self, lc_T_x: Array, background: tuple[float, ...], only: list[str], frame_index: int) -> tuple[U8, U8]:
        """Both eyes' images of the ``only`` objects, drawn as if the cart frame stood at ``lc_T_x``
        from the left camera (the right eye through the twin's true stereo rig)."""
        out = []
        for eye, c_T_lc in zip(self.eyes, (np.eye(4), self.twin.endoscope.rc_T_lc()), strict=True):
            img = self._view(eye, c_T_lc @ lc_T_x, background, only=only)
            out.append(eye.finish(img, frame_index))
        return out[0], out[1]

    def render_target(
        self, lc_T_target: Array, texture: U8, size_m: tuple[float, float], frame_index: int = 0
    ) -> tuple[U8, U8]:
        """Stereo view of a flat target alone (a calibration board) at ``lc_T_target``.

        The target is a quad of ``size_m`` (width, height) centred on its frame's origin, facing +z,
        texture top row towards +y... as :func:`dvstear.render.meshes.quad` lays it.
        """
        name = "calibration/target"
        for eye in self.eyes:
            if name in eye.scene:
                eye.scene.remove(name)
        edge = min(size_m) / 16.0
        self._add(name, quad(*size_m), color=(1, 1, 1), texture_rgb=texture, specular=0.05, edge_m=edge)
        try:
            self._pose(name, np.eye(4))
            return self._stereo(lc_T_target, (0.25, 0.25, 0.25), [name], frame_index)
        finally:
            for eye in self.eyes:
                eye.scene.remove(name)

    def render_task_at(self, lc_T_s: Array, frame_index: int = 0) -> tuple[U8, U8]:
        """Stereo view of the task alone (its parts, wire and markers; not the table under it, no
        instrument, no object) as if it stood at ``lc_T_s`` from the left camera: a task carried by
        hand in front of a still endoscope, as the paper's tracker validation (Table V) moves its
        target."""
        shown = [
            n for n in self.eyes[0].scene._objects if n != "table" and not n.startswith(("PSM", "object/", "held/"))
        ]
        return self._stereo(lc_T_s @ invert(self.cart_T_s), (0.02, 0.02, 0.02), shown, frame_index)

    def release(self) -> None:
        for eye in self.eyes:
            eye.scene.release()
