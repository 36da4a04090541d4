"""Procedural triangle meshes (box, cylinder, sphere, torus, tube along a path, quad) and STL/OBJ loading.

Hand-written because the shapes are simple and exact dimensions matter (an 8.3 mm shaft, a 9.1 mm
clevis); a mesh library would add a dependency for a few dozen lines. Meshes are in metres, in
their own part frame, counter-clockwise triangles seen from outside.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.errors import DvstearError
from dvstear.geometry.transforms import transform_points

F32 = NDArray[np.float32]

__all__ = ["Mesh", "box", "cylinder", "quad", "sphere", "torus", "tube"]

#: subdivided meshes by their content and edge length (:meth:`Mesh.subdivided`), the oldest dropped first
_SUBDIVIDED: dict[bytes, Mesh] = {}


@dataclass(frozen=True)
class Mesh:
    """Vertex positions (N, 3), normals (N, 3), texture coordinates (N, 2), triangles (M, 3)."""

    positions: F32
    normals: F32
    uvs: F32
    triangles: NDArray[np.uint32]

    def __post_init__(self) -> None:
        n = len(self.positions)
        if self.normals.shape != (n, 3) or self.uvs.shape != (n, 2) or self.triangles.ndim != 2:
            raise DvstearError("mesh arrays have inconsistent shapes")
        if self.triangles.size and int(self.triangles.max()) >= n:
            raise DvstearError("mesh triangle indices exceed the vertex count")

    def transformed(self, a_T_mesh: ArrayLike) -> Mesh:
        T = np.asarray(a_T_mesh, dtype=np.float64)
        pos = transform_points(T, self.positions)
        nrm = self.normals @ np.linalg.inv(T[:3, :3]).T
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        return Mesh(pos.astype(np.float32), nrm.astype(np.float32), self.uvs, self.triangles)

    @staticmethod
    def merge(*meshes: Mesh) -> Mesh:
        offsets = np.cumsum([0] + [len(m.positions) for m in meshes[:-1]])
        return Mesh(
            np.concatenate([m.positions for m in meshes]).astype(np.float32),
            np.concatenate([m.normals for m in meshes]).astype(np.float32),
            np.concatenate([m.uvs for m in meshes]).astype(np.float32),
            np.concatenate([m.triangles + o for m, o in zip(meshes, offsets, strict=True)]).astype(np.uint32),
        )

    def interleaved(self) -> F32:
        """(N, 8) float32: position, normal, uv, as the shaders read them."""
        return np.hstack([self.positions, self.normals, self.uvs]).astype(np.float32)

    def subdivided(self, max_edge: float) -> Mesh:
        """This mesh with every edge longer than ``max_edge`` (metres) split at its midpoint.

        For a lens model applied per vertex: straight edges between vertices must stay within a
        fraction of a pixel of the curves the lens makes of them. Midpoints are shared by the two
        triangles of an edge (no cracks); a triangle with one, two or three long edges becomes two,
        three or four. Normals and texture coordinates are interpolated. Written by hand: the mesh
        libraries on PyPI (trimesh, open3d) subdivide uniformly or not at all by edge length.

        Kept per process by content (every renderer of a task subdivides the same meshes).
        """
        h = hashlib.sha1(repr(float(max_edge)).encode())
        for a in (self.positions, self.normals, self.uvs, self.triangles):
            h.update(np.ascontiguousarray(a).tobytes())
        key = h.digest()
        done = _SUBDIVIDED.get(key)
        if done is None:
            done = _SUBDIVIDED[key] = self._subdivide(max_edge)
            while len(_SUBDIVIDED) > 512:
                _SUBDIVIDED.pop(next(iter(_SUBDIVIDED)))
        return done

    def _subdivide(self, max_edge: float) -> Mesh:
        pos = self.positions.astype(np.float64)
        nrm = self.normals.astype(np.float64)
        uv = self.uvs.astype(np.float64)
        tri = self.triangles.astype(np.int64)
        for _ in range(32):
            if not len(tri):
                break
            e = np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1)  # (M, 3, 2)
            length = np.linalg.norm(pos[e[..., 0]] - pos[e[..., 1]], axis=2)
            long_ = length > max_edge
            if not long_.any():
                break
            keys = np.sort(e[long_], axis=1)
            uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
            mid = len(pos) + np.arange(len(uniq))
            pos = np.vstack([pos, 0.5 * (pos[uniq[:, 0]] + pos[uniq[:, 1]])])
            n = nrm[uniq[:, 0]] + nrm[uniq[:, 1]]
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            nrm = np.vstack([nrm, n])
            uv = np.vstack([uv, 0.5 * (uv[uniq[:, 0]] + uv[uniq[:, 1]])])
            m = np.full((len(tri), 3), -1, dtype=np.int64)  # the midpoint of edge k of each triangle
            m[long_] = mid[inverse.ravel()]
            out = []
            for t, mk in zip(tri, m, strict=True):
                a, b, c = t
                ab, bc, ca = mk
                if ab < 0 and bc < 0 and ca < 0:
                    out.append((a, b, c))
                elif ab >= 0 and bc >= 0 and ca >= 0:
                    out += [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
                else:
                    # rotate so that the split edges come first, then fan
                    for _r in range(3):
                        if mk[0] >= 0 and (mk[2] < 0 or mk[1] >= 0):
                            break
                        a, b, c = b, c, a
                        mk = np.roll(mk, -1)
                        ab, bc, ca = mk
                    if bc < 0:  # one edge (a-b) split
                        out += [(a, ab, c), (ab, b, c)]
                    else:  # a-b and b-c split
                        out += [(a, ab, c), (ab, b, bc), (ab, bc, c)]
            tri = np.asarray(out, dtype=np.int64)
        return Mesh(pos.astype(np.float32), nrm.astype(np.float32), uv.astype(np.float32), tri.astype(np.uint32))

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.positions.min(axis=0), self.positions.max(axis=0)


def _mesh(pos: ArrayLike, nrm: ArrayLike, uv: ArrayLike, tri: ArrayLike) -> Mesh:
    return Mesh(
        np.asarray(pos, dtype=np.float32).reshape(-1, 3),
        np.asarray(nrm, dtype=np.float32).reshape(-1, 3),
        np.asarray(uv, dtype=np.float32).reshape(-1, 2),
        np.asarray(tri, dtype=np.uint32).reshape(-1, 3),
    )


def quad(width: float, height: float) -> Mesh:
    """A rectangle in the xy plane centred on the origin, facing +z; uv (0, 0) at (-x, +y)."""
    w, h = width / 2, height / 2
    pos = [[-w, h, 0], [w, h, 0], [w, -h, 0], [-w, -h, 0]]
    uv = [[0, 0], [1, 0], [1, 1], [0, 1]]
    return _mesh(pos, [[0, 0, 1]] * 4, uv, [[0, 2, 1], [0, 3, 2]])


def box(size: ArrayLike, max_edge: float | None = None) -> Mesh:
    """An axis-aligned box of ``size`` (x, y, z) centred on the origin.

    With ``max_edge`` (metres) each face is a grid whose cells are at most that long, so that a
    lens model applied per vertex (the ghost renderer) bends the edges as the lens does.
    """
    half = np.asarray(size, dtype=np.float64).reshape(3) / 2
    pos: list[np.ndarray] = []
    nrm: list[np.ndarray] = []
    uv: list[np.ndarray] = []
    tri: list[list[int]] = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            v = np.cross(n, u)
            du, dv = u * half, v * half
            lu, lv = 2 * np.linalg.norm(du), 2 * np.linalg.norm(dv)
            nu = max(1, int(np.ceil(lu / max_edge))) if max_edge else 1
            nv = max(1, int(np.ceil(lv / max_edge))) if max_edge else 1
            a, b = np.meshgrid(np.linspace(-1.0, 1.0, nu + 1), np.linspace(-1.0, 1.0, nv + 1), indexing="ij")
            grid = n * half + a.reshape(-1, 1) * du + b.reshape(-1, 1) * dv
            base = len(pos)
            pos += list(grid)
            nrm += [n] * len(grid)
            uv += list(np.stack([(a.ravel() + 1) / 2, 1 - (b.ravel() + 1) / 2], axis=1))
            for i in range(nu):
                for j in range(nv):
                    k = base + i * (nv + 1) + j
                    tri += [[k, k + nv + 1, k + nv + 2], [k, k + nv + 2, k + 1]]
    return _mesh(pos, nrm, uv, tri)


def cylinder(
    radius: float, length: float, segments: int = 24, caps: bool = True, rings: int = 1, cuts: ArrayLike | None = None
) -> Mesh:
    """A cylinder along z from 0 to ``length``, its side cut into ``rings`` equal bands along z
    (or at the heights ``cuts``, strictly increasing from 0 to ``length``)."""
    ang = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
    zs = np.linspace(0.0, length, rings + 1) if cuts is None else np.asarray(cuts, dtype=np.float64)
    if zs[0] != 0.0 or abs(zs[-1] - length) > 1e-12 or np.any(np.diff(zs) <= 0):
        raise DvstearError("cylinder cuts must increase strictly from 0 to the length")
    rings = len(zs) - 1
    pos = np.concatenate([ring * radius + [0, 0, z] for z in zs])
    nrm = np.concatenate([ring] * (rings + 1))
    uv = np.concatenate([np.stack([ang / (2 * np.pi), np.full_like(ang, z / length)], 1) for z in zs])
    m = segments + 1
    tri = []
    for r in range(rings):
        b = r * m
        tri += [[b + i, b + i + 1, b + m + i + 1] for i in range(segments)]
        tri += [[b + i, b + m + i + 1, b + m + i] for i in range(segments)]
    side = _mesh(pos, nrm, uv, tri)
    if not caps:
        return side
    parts = [side]
    for z, sign in ((0.0, -1.0), (length, 1.0)):
        center = [[0.0, 0.0, z]]
        rim = ring[:-1] * radius + [0, 0, z]
        cpos = np.concatenate([center, rim])
        cn = np.tile([0.0, 0.0, sign], (segments + 1, 1))
        cuv = np.concatenate([[[0.5, 0.5]], 0.5 + 0.5 * ring[:-1, :2]])
        if sign > 0:
            ctri = [[0, 1 + i, 1 + (i + 1) % segments] for i in range(segments)]
        else:
            ctri = [[0, 1 + (i + 1) % segments, 1 + i] for i in range(segments)]
        parts.append(_mesh(cpos, cn, cuv, ctri))
    return Mesh.merge(*parts)


def sphere(radius: float, rings: int = 12, segments: int = 18) -> Mesh:
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    n = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], axis=-1).reshape(-1, 3)
    uv = np.stack([pp / (2 * np.pi), tt / np.pi], axis=-1).reshape(-1, 2)
    w = segments + 1
    tri = []
    for i in range(rings):
        for j in range(segments):
            a, b = i * w + j, (i + 1) * w + j
            tri += [[a, b, b + 1], [a, b + 1, a + 1]]
    return _mesh(n * radius, n, uv, tri)


def torus(major_radius: float, minor_radius: float, segments: int = 32, sides: int = 12) -> Mesh:
    """A torus in the xy plane (axis z) centred on the origin."""
    u = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    v = np.linspace(0.0, 2.0 * np.pi, sides + 1)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    center = np.stack([np.cos(uu), np.sin(uu), np.zeros_like(uu)], axis=-1)
    nrm = np.stack([np.cos(vv) * np.cos(uu), np.cos(vv) * np.sin(uu), np.sin(vv)], axis=-1)
    pos = center * major_radius + nrm * minor_radius
    uv = np.stack([uu / (2 * np.pi), vv / (2 * np.pi)], axis=-1)
    w = sides + 1
    tri = []
    for i in range(segments):
        for j in range(sides):
            a, b = i * w + j, (i + 1) * w + j
            tri += [[a, b, b + 1], [a, b + 1, a + 1]]
    return _mesh(pos.reshape(-1, 3), nrm.reshape(-1, 3), uv.reshape(-1, 2), tri)


def tube(path: ArrayLike, radius: float, sides: int = 10) -> Mesh:
    """A tube of ``radius`` along a polyline ``path`` (N, 3), with parallel-transport frames."""
    pts = np.asarray(path, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise DvstearError("tube path must be an (N, 3) polyline with N >= 2")
    tangents = np.gradient(pts, axis=0)
    tangents /= np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-12)
    ref = np.array([0.0, 0.0, 1.0]) if abs(tangents[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normal = np.cross(tangents[0], ref)
    normal /= np.linalg.norm(normal)
    ang = np.linspace(0.0, 2.0 * np.pi, sides + 1)
    pos, nrm, uv = [], [], []
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    for i, (p, t) in enumerate(zip(pts, tangents, strict=True)):
        normal = normal - (normal @ t) * t  # parallel transport
        normal /= np.linalg.norm(normal)
        binormal = np.cross(t, normal)
        ring = np.cos(ang)[:, None] * normal + np.sin(ang)[:, None] * binormal
        pos.append(p + radius * ring)
        nrm.append(ring)
        uv.append(np.stack([np.full_like(ang, arc[i] / max(arc[-1], 1e-12)), ang / (2 * np.pi)], axis=1))
    w = sides + 1
    tri = []
    for i in range(len(pts) - 1):
        for j in range(sides):
            a, b = i * w + j, (i + 1) * w + j
            tri += [[a, b, b + 1], [a, b + 1, a + 1]]
    return _mesh(np.concatenate(pos), np.concatenate(nrm), np.concatenate(uv), tri)
