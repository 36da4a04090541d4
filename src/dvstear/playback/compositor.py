"""Ghosts composited onto incoming stereo frames.

At each frame: the recording time from the :class:`PlaybackClock`, each PSM's parts in the task
frame from the :class:`GhostTrajectory`, the task seen from each eye *now* by paper eq. 3 with the
ECM pose at the frame's own stamp (:meth:`TaskCalibration.lc_T_s`), then the ghost layer of each eye
(:class:`GhostRenderer`, tiles the ghosts cover only) blended in place. The GL driver draws one eye
while this thread copies or blends the other. Nothing is allocated per frame beyond small pose
arrays; the output images are either the caller's buffers, the compositor's own, or (``in_place``)
the input frames themselves.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.camera.model import CameraModel
from dvstear.chain import TaskCalibration
from dvstear.errors import DvstearError
from dvstear.kinematics.tools import InstrumentGeometry
from dvstear.playback.trajectory import PART_ORDER, GhostTrajectory
from dvstear.render.ghost import GhostPart, GhostRenderer, GhostStyle
from dvstear.render.instrument import instrument_meshes, load_cad_parts
from dvstear.render.layer import GhostLayer, composite_layer, composite_scratch
from dvstear.render.meshes import Mesh

if TYPE_CHECKING:
    from dvstear.registration.tracking import TaskTracker

Array = NDArray[np.float64]
U8 = NDArray[np.uint8]

__all__ = ["Compositor", "GhostPoses", "ghost_parts"]

#: edges of the procedural ghost meshes are cut to this length (per-vertex lens model; see ghost.vert)
GHOST_MAX_EDGE_M = 0.004


def ghost_parts(geometries: dict[str, InstrumentGeometry], cad: dict[str, str] | None = None) -> list[GhostPart]:
    """Ghost parts of each PSM in :data:`PART_ORDER`: procedural, or a lab's CAD description per PSM."""
    out = []
    for psm, geo in geometries.items():
        meshes: dict[str, Mesh]
        if cad and psm in cad:
            meshes = load_cad_parts(cad[psm], geo)
        else:
            meshes = instrument_meshes(geo, max_edge_m=GHOST_MAX_EDGE_M)
        out += [GhostPart(psm, part, meshes[part]) for part in PART_ORDER]
    return out


@dataclass
class GhostPoses:
    """Where the ghosts are at one recording time: ``s_T_part`` per part (NaN where not valid)."""

    rec_ns: int
    s_T_parts: Array  # (P, 4, 4)
    valid: dict[str, bool]


class Compositor:
    """Composites the recorded instruments of ``trajectory`` onto stereo frames.

    ``calibration`` is the *current* session's (novice side): its registration ``lci_T_s`` /
    ``rci_T_s``, hand-eye and ``cart_T_ecmi``. ``psms`` selects which PSMs to show (both by default).
    """

    def __init__(
        self,
        trajectory: GhostTrajectory,
        calibration: TaskCalibration,
        cameras: tuple[CameraModel, CameraModel],
        style: GhostStyle | None = None,
        psms: tuple[str, ...] | None = None,
        cad: dict[str, str] | None = None,
        samples: int = 0,
        layer_scale: int | str = "auto",
        ctx: object | None = None,
    ) -> None:
        self.trajectory = trajectory
        self.calibration = calibration
        self.cameras = cameras
        self.psms = psms or trajectory.psms
        unknown = set(self.psms) - set(trajectory.psms)
        if unknown:
            raise DvstearError(f"the recording has no {sorted(unknown)} (it has {list(trajectory.psms)})")
        geos = {p: trajectory.tracks[p].geometry for p in self.psms}
        self.renderer = GhostRenderer(
            cameras, ghost_parts(geos, cad), style=style, samples=samples, layer_scale=layer_scale, ctx=ctx
        )
        self._n = len(self.renderer.parts)
        self._scratch = composite_scratch(max(c.width for c in cameras), max(c.height for c in cameras))
        self._outs: list[U8 | None] = [None, None]
        self.last_layers: tuple[GhostLayer, GhostLayer] | None = None
        self._style = self.renderer.style
        #: where the task is seen from per frame when not from the kinematics alone (``--ecm-tracking``)
        self.tracker: TaskTracker | None = None
        #: PSMs drawn in the warning colour now (an ``rcm`` ghost the novice's arm cannot hold)
        self.warned: frozenset[str] = frozenset()

    @property
    def style(self) -> GhostStyle:
        """The style as chosen (without the warning colour of the moment)."""
        return self._style

    def set_style(self, style: GhostStyle) -> None:
        self._style = style
        self._apply_style()

    def _apply_style(self) -> None:
        from dvstear.playback.rcm import WARNING_COLOR

        style = self._style
        if self.warned:
            style = dataclasses.replace(style, colors={**style.colors, **dict.fromkeys(self.warned, WARNING_COLOR)})
        self.renderer.apply_style(style)

    def poses(self, rec_ns: int) -> GhostPoses:
        out = np.full((self._n, 4, 4), np.nan)
        valid = {}
        for k, psm in enumerate(self.psms):
            parts = self.trajectory.parts_s(psm, rec_ns)
            valid[psm] = parts is not None
            if parts is not None:
                out[4 * k : 4 * k + 4] = parts
        return GhostPoses(rec_ns, out, valid)

    def eye_T_s(self, cart_T_ecm: ArrayLike) -> tuple[Array, Array]:
        """Eq. 3 for both eyes at this ECM pose (or the tracker's views of this frame)."""
        if self.tracker is not None:
            return self.tracker.views(np.asarray(cart_T_ecm, dtype=np.float64))
        return self.calibration.lc_T_s(cart_T_ecm), self.calibration.rc_T_s(cart_T_ecm)

    def composite(
        self,
        left: U8,
        right: U8,
        cart_T_ecm: ArrayLike,
        rec_ns: int,
        out: tuple[U8, U8] | None = None,
        in_place: bool = False,
    ) -> tuple[U8, U8]:
        """Both eyes with the ghosts at recording time ``rec_ns``, the ECM at ``cart_T_ecm``.

        By default the inputs are untouched and the results go to the compositor's own buffers
        (or ``out``); ``in_place=True`` draws on the inputs themselves.
        """
        poses = self.poses(rec_ns)
        warned = frozenset(p for p in self.psms if poses.valid[p] and self.trajectory.warning(p, rec_ns))
        if warned != self.warned:  # only when it changes: a style is a uniform upload per program
            self.warned = warned
            self._apply_style()
        return self.composite_poses(left, right, cart_T_ecm, poses.s_T_parts, out, in_place)

    def composite_poses(
        self,
        left: U8,
        right: U8,
        cart_T_ecm: ArrayLike,
        s_T_parts: Array,
        out: tuple[U8, U8] | None = None,
        in_place: bool = False,
    ) -> tuple[U8, U8]:
        T = np.asarray(cart_T_ecm, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise DvstearError("the ECM pose for this frame is missing or not finite; frame left without ghosts")
        views = self.eye_T_s(T)
        imgs = (left, right)
        for eye, img in enumerate(imgs):
            if img.shape != (self.cameras[eye].height, self.cameras[eye].width, 3):
                raise DvstearError(
                    f"{('left', 'right')[eye]} frame is {img.shape[1]}x{img.shape[0]}, "
                    f"the camera calibration is {self.cameras[eye].width}x{self.cameras[eye].height}"
                )
        r = self.renderer
        # the GL driver draws one eye while this thread copies or blends the other (2 cores busy)
        r.prepare([views[0] @ s_T_parts, views[1] @ s_T_parts])
        r.submit(0)
        if in_place:
            dst = imgs
        else:
            dst = out if out is not None else (self._buffer(0, left), self._buffer(1, right))
            np.copyto(dst[0], left)
            np.copyto(dst[1], right)
        layer0 = r.collect(0)
        r.submit(1)
        composite_layer(dst[0], layer0, self._scratch)
        layer1 = r.collect(1)
        composite_layer(dst[1], layer1, self._scratch)
        self.last_layers = (layer0, layer1)
        return dst[0], dst[1]

    def _buffer(self, eye: int, like: U8) -> U8:
        buf = self._outs[eye]
        if buf is None or buf.shape != like.shape:
            buf = self._outs[eye] = np.empty_like(like)
        return buf

    def release(self) -> None:
        self.renderer.release()
