"""Procedural meshes of an instrument's four rigid parts, each in its own part frame.

Shared by the twin (opaque instruments in the endoscope view) and the ghost renderer, so both draw
the same tool. Frames are those of :class:`dvstear.kinematics.tools.InstrumentGeometry`:
``shaft`` (origin on the pitch axis, z along the shaft towards the tip: the shaft is drawn behind
the origin), ``body`` (the clevis, along x from the pitch to the yaw axis), ``jaw_left``/``jaw_right``
(from the jaw pivot along z, on the +y and -y side).
"""

from __future__ import annotations

import numpy as np

from dvstear.kinematics.tools import InstrumentGeometry
from dvstear.render.meshes import Mesh, box, cylinder

__all__ = ["PARTS", "instrument_meshes"]

PARTS = ("shaft", "body", "jaw_left", "jaw_right")


def _translation(x: float, y: float, z: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = (x, y, z)
    return out


def instrument_meshes(geometry: InstrumentGeometry, segments: int = 32) -> dict[str, Mesh]:
    """Meshes of the four parts (metres), keyed like :meth:`InstrumentGeometry.part_poses`."""
    dims = geometry.dimensions
    shaft = cylinder(dims.shaft_diameter_m / 2, dims.shaft_length_m, segments=segments)
    shaft = shaft.transformed(_translation(0.0, 0.0, -dims.shaft_length_m - 0.0015))
    rot_z_to_x = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    body = cylinder(dims.body_diameter_m / 2 * 0.92, geometry.pitch_to_yaw_m + 0.003, segments=segments - 4)
    body = body.transformed(rot_z_to_x @ _translation(0.0, 0.0, -0.0015))
    jaw = box([dims.jaw_width_m, dims.jaw_thickness_m, dims.jaw_length_m])
    return {
        "shaft": shaft,
        "body": body,
        "jaw_left": jaw.transformed(_translation(0.0, dims.jaw_thickness_m / 2, dims.jaw_length_m / 2)),
        "jaw_right": jaw.transformed(_translation(0.0, -dims.jaw_thickness_m / 2, dims.jaw_length_m / 2)),
    }
