"""Meshes of an instrument's four rigid parts, each in its own part frame: procedural or a lab's CAD.

Shared by the twin (opaque instruments in the endoscope view) and the ghost renderer, so both draw
the same tool. Frames are those of :class:`dvstear.kinematics.tools.InstrumentGeometry`:
``shaft`` (origin on the pitch axis, z along the shaft towards the tip: the shaft is drawn behind
the origin), ``body`` (the clevis, along x from the pitch to the yaw axis), ``jaw_left``/``jaw_right``
(from the jaw pivot along z, on the +y and -y side).

A lab's own CAD meshes are described by a YAML file, one entry per part::

    units: mm                      # of the mesh files (m, mm, cm, inch)
    parts:
      shaft:     {file: shaft.stl, part_T_mesh: {xyz: [0, 0, 0], rpy_deg: [0, 0, 0]}}
      body:      {file: clevis.obj}
      jaw_left:  {file: jaw.stl, part_T_mesh: [[...4x4...]]}
      jaw_right: {file: jaw.stl, part_T_mesh: {xyz: [0, 0, 0], rpy_deg: [180, 0, 0]}}

``part_T_mesh`` maps the mesh file's coordinates into the part frame above (a 4x4 matrix, or xyz
in the file's units plus roll-pitch-yaw in degrees); parts left out keep the procedural mesh.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from dvstear.errors import ConfigError
from dvstear.kinematics.tools import InstrumentGeometry
from dvstear.render.meshes import Mesh, box, cylinder
from dvstear.yamlfile import safe_load

__all__ = ["PARTS", "instrument_meshes", "load_cad_parts", "load_mesh_file"]

PARTS = ("shaft", "body", "jaw_left", "jaw_right")
UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "inch": 0.0254, "in": 0.0254}


def _translation(x: float, y: float, z: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = (x, y, z)
    return out


def instrument_meshes(
    geometry: InstrumentGeometry, segments: int = 32, max_edge_m: float | None = None
) -> dict[str, Mesh]:
    """Meshes of the four parts (metres), keyed like :meth:`InstrumentGeometry.part_poses`.

    ``max_edge_m`` bounds the length of the edges along the shaft and of the jaws' faces (the ghost
    renderer applies the lens model per vertex, so long edges must be cut to bend as the lens does).
    """
    dims = geometry.dimensions
    length = dims.shaft_length_m
    cuts = None
    if max_edge_m:
        # bands of max_edge_m at the tip growing by 20 % each towards the far end (seen smaller, or not at all)
        steps = [max_edge_m]
        while sum(steps) < length:
            steps.append(steps[-1] * 1.2)
        cuts = length - np.concatenate([[0.0], np.cumsum(steps)])[::-1]
        cuts[0] = 0.0
    shaft = cylinder(dims.shaft_diameter_m / 2, length, segments=segments, cuts=cuts)
    shaft = shaft.transformed(_translation(0.0, 0.0, -dims.shaft_length_m - 0.0015))
    rot_z_to_x = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    body = cylinder(dims.body_diameter_m / 2 * 0.92, geometry.pitch_to_yaw_m + 0.003, segments=segments - 4)
    body = body.transformed(rot_z_to_x @ _translation(0.0, 0.0, -0.0015))
    jaw = box([dims.jaw_width_m, dims.jaw_thickness_m, dims.jaw_length_m], max_edge=max_edge_m)
    return {
        "shaft": shaft,
        "body": body,
        "jaw_left": jaw.transformed(_translation(0.0, dims.jaw_thickness_m / 2, dims.jaw_length_m / 2)),
        "jaw_right": jaw.transformed(_translation(0.0, -dims.jaw_thickness_m / 2, dims.jaw_length_m / 2)),
    }


def load_mesh_file(path: str | os.PathLike[str], scale: float = 1.0) -> Mesh:
    """A triangle mesh from an STL (binary or ASCII) or OBJ file, scaled to metres (trimesh reads it)."""
    import trimesh

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: mesh file not found")
    try:
        loaded = trimesh.load(p, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds on bad files
        raise ConfigError(f"{p}: cannot read mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ConfigError(f"{p}: no triangles in this mesh file")
    pos = np.asarray(loaded.vertices, dtype=np.float64) * scale
    if not np.isfinite(pos).all():
        raise ConfigError(f"{p}: mesh has NaN or infinite vertices")
    nrm = np.asarray(loaded.vertex_normals, dtype=np.float64)
    uv = np.zeros((len(pos), 2))
    return Mesh(
        pos.astype(np.float32), nrm.astype(np.float32), uv.astype(np.float32), np.asarray(loaded.faces, np.uint32)
    )


def _pose(entry: Any, scale: float, where: str) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    if entry is None:
        return np.eye(4)
    if isinstance(entry, list):
        T = np.asarray(entry, dtype=np.float64)
        if T.shape != (4, 4):
            raise ConfigError(f"{where}: part_T_mesh must be a 4x4 matrix or {{xyz, rpy_deg}}")
        T = T.copy()
        T[:3, 3] *= scale
        return T
    if isinstance(entry, dict):
        T = np.eye(4)
        T[:3, 3] = np.asarray(entry.get("xyz", [0, 0, 0]), dtype=np.float64) * scale
        T[:3, :3] = Rotation.from_euler("xyz", entry.get("rpy_deg", [0, 0, 0]), degrees=True).as_matrix()
        return T
    raise ConfigError(f"{where}: part_T_mesh must be a 4x4 matrix or {{xyz, rpy_deg}}")


def load_cad_parts(description: str | os.PathLike[str], geometry: InstrumentGeometry | None = None) -> dict[str, Mesh]:
    """The four part meshes from a lab's CAD description file (see the module docstring).

    Parts the file does not name come from :func:`instrument_meshes` of ``geometry`` (required then).
    """
    import yaml

    path = Path(description)
    try:
        doc = safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read the CAD description ({exc})") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("parts"), dict):
        raise ConfigError(f"{path}: expected a mapping with 'parts'")
    units = doc.get("units", "m")
    if units not in UNITS:
        raise ConfigError(f"{path}: units must be one of {sorted(UNITS)}, got {units!r}")
    scale = UNITS[units]
    unknown = set(doc["parts"]) - set(PARTS)
    if unknown:
        raise ConfigError(f"{path}: unknown parts {sorted(unknown)}; parts are {list(PARTS)}")
    out: dict[str, Mesh] = {}
    for name, entry in doc["parts"].items():
        where = f"{path}: parts.{name}"
        if not isinstance(entry, dict) or "file" not in entry:
            raise ConfigError(f"{where}: needs a 'file'")
        mesh = load_mesh_file(path.parent / entry["file"], scale)
        out[name] = mesh.transformed(_pose(entry.get("part_T_mesh"), scale, where))
    missing = [p for p in PARTS if p not in out]
    if missing:
        if geometry is None:
            raise ConfigError(f"{path}: parts {missing} not described and no instrument geometry to draw them")
        procedural = instrument_meshes(geometry, max_edge_m=0.004)
        out.update({p: procedural[p] for p in missing})
    return {p: out[p] for p in PARTS}
