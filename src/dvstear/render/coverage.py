"""Which tiles of the image the ghosts can touch, in plain numpy (and OpenCV's polygon fill).

The CPU projects points along each part's bounding prism (an octagonal prism round its mesh) for
all eyes at once through the shader's lens model (:mod:`dvstear.render.lens`), fills each part's
convex hull into a grid of 8 px cells, and keeps the 64-row bands, split into runs, that the hulls
touch: the renderer resets, reads back and blends only those, so the per-frame work is proportional
to what the ghosts cover.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.camera.model import CameraModel
from dvstear.render.lens import lens_params, pixels_from_normalized

Array = NDArray[np.float64]
Rect = tuple[int, int, int, int]

__all__ = ["BAND_PX", "CELL_PX", "GAP_PX", "PRISM_EDGES", "TileCoverage", "bounding_prism"]

# 24 edges of an octagonal prism (corners 0-7 one end, 8-15 the other, in order round the axis)
PRISM_EDGES = np.array(
    [(k, (k + 1) % 8) for k in range(8)] + [(8 + k, 8 + (k + 1) % 8) for k in range(8)] + [(k, 8 + k) for k in range(8)]
)
EDGE_STEP_M = 0.01  # coverage samples the parts' bounding-prism edges every 10 mm (2 to 12 points an edge):
EDGE_SAMPLES_MAX = 12  # the lens bends an edge between samples by well under the padding
CELL_PX = 8  # coverage is estimated on a grid of 8 px cells...
BAND_PX = 64  # ...and read back and composited in bands of 64 rows (llvmpipe's tile height),
GAP_PX = 48  # split where a band has this much uncovered width
WRIST_PARTS = frozenset({"body", "jaw_left", "jaw_right"})  # hulled together in coverage


def bounding_prism(points: ArrayLike) -> Array:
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


class TileCoverage:
    """Coverage of a fixed set of parts in a fixed set of cameras.

    Parameters
    ----------
    cameras: the eyes (their lens models and sizes).
    parts: ``(psm, part name, mesh vertices (N, 3) in the part's frame, metres)`` per part.
    pad_px: margin round every hull (pixels).
    near_m: the renderer's near plane: edges are clipped to it before sampling.
    """

    def __init__(
        self,
        cameras: Sequence[CameraModel],
        parts: Sequence[tuple[str, str, ArrayLike]],
        pad_px: int = 4,
        near_m: float = 0.002,
    ) -> None:
        self.cameras = list(cameras)
        self.part_names = [(psm, name) for psm, name, _ in parts]
        self.pad_px, self.near_m = int(pad_px), float(near_m)
        self._corners = np.stack([bounding_prism(v) for _, _, v in parts])  # (P, 16, 3) each part's prism
        self._cam_params = np.stack([lens_params(c) for c in self.cameras])
        self._init_edge_samples()
        # coverage grid of all eyes, stacked: per eye whole bands of cells, at least two spare rows
        # below the image (cleared after drawing the hulls but the first, so that dilating one
        # eye's grid never reaches the next), rows padded to whole uint64 words
        per_band = BAND_PX // CELL_PX
        self._cells_w = max(-(-c.width // CELL_PX) for c in self.cameras)
        self._cells_h = [-(-c.height // CELL_PX) for c in self.cameras]
        bands = max(-(-(h + 2) // per_band) for h in self._cells_h)
        self._cells = np.zeros((len(self.cameras), bands * per_band, -(-self._cells_w // 8) * 8), np.uint8)
        self._band_cols = np.zeros((len(self.cameras) * bands, self._cells.shape[2]), np.uint8)
        self._runs = np.zeros((len(self._band_cols), self._cells_w + 2), np.int8)
        self._kernel = np.ones((3, 3), np.uint8)
        self._gap_kernel = np.ones((1, GAP_PX // CELL_PX + 1), np.uint8)

    def _init_edge_samples(self) -> None:
        """Where coverage samples the parts' bounding prisms: edges (as corner rows of all parts) and
        points along them, more points on longer edges, grouped by part."""
        P, nc = self._corners.shape[:2]
        self._edge_part = np.repeat(np.arange(P), len(PRISM_EDGES))
        self._edge_a = (self._edge_part * nc + np.tile(PRISM_EDGES[:, 0], P)).astype(np.intp)
        self._edge_b = (self._edge_part * nc + np.tile(PRISM_EDGES[:, 1], P)).astype(np.intp)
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
        for k, (psm, name) in enumerate(self.part_names):
            prev = self.part_names[k - 1] if k else None
            if prev is not None and name in WRIST_PARTS and prev[1] in WRIST_PARTS and prev[0] == psm:
                groups[-1].append(k)
            else:
                groups.append([k])
        self._hull_starts = np.array([starts[g[0]] for g in groups] + [starts[-1]], dtype=np.intp)

    def outline(self, eyes: list[int], c_T_parts: Array, visible: NDArray[np.bool_]) -> tuple[Array, NDArray[np.bool_]]:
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
        return pixels_from_normalized(x, y, cam[:, None, 0:5], cam[:, None, 5:13], cam[:, 13:14]), keep[:, se]

    def rects(
        self, eyes: list[int], c_T_parts: Array, visible: NDArray[np.bool_]
    ) -> list[list[tuple[int, int, int, int]]]:
        """Per eye of ``eyes``: rectangles (x0, y0, w, h), one per band of 64 rows, that cover the visible
        parts (``c_T_parts`` (E, P, 4, 4), ``visible`` (E, P)); one projection for all eyes (the cost is per call)."""
        pad = self.pad_px
        cells = self._cells
        cells[...] = 0
        if visible.any():
            uv, valid = self.outline(eyes, c_T_parts, visible)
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
        """The rectangles of :meth:`rects` of every eye from the cell grid (all eyes at once)."""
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
        sizes = [c.size for c in self.cameras]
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
