"""Task definition files: schema, loading and validation.

Schema (YAML, metres, task frame ``s``: origin on the top of the base, z up, x to the right as the
surgeon faces the task, y away from the surgeon)::

    name: wire-chaser                  # required
    description: ...                   # optional
    aruco:
      dictionary: DICT_4X4_50          # an OpenCV predefined dictionary name
      markers:                         # the lookup table WP: id -> 4 corners in the task frame
        - id: 0
          corners: [[x, y, z], ...]    # 4 points, OpenCV order: top-left, top-right, bottom-right,
                                       # bottom-left, as seen looking at the printed marker
    fiducials:                         # touch points for the API correction (task frame)
      - {name: m0_c0, position: [x, y, z]}
    geometry:                          # what the twin renders (optional for a real task)
      - name: base
        shape: box                     # box | cylinder | sphere | torus | tube
        size: [sx, sy, sz]             # box; cylinder: radius, length (along z); sphere: radius;
                                       # torus: major_radius, minor_radius; tube: points, radius
        pose: {translation: [x, y, z], rpy_deg: [roll, pitch, yaw]}   # s_T_part, optional
        color: [r, g, b]               # 0..1, optional
    wire_chaser:                       # only for wire-chaser tasks
      wire: {points: [[x, y, z], ...], radius: r}
      ring: {major_radius: R, minor_radius: r, stem_length: l}
      marks: {start: 0.08, half_way: 0.5, end: 0.92}   # fractions of the wire's arc length
    pick_and_place:                    # only for pick-and-place tasks
      posts: [{name: F1, row: front, base: [x, y, z], height: h, radius: r}, ...]
      beads: {count: 10, major_radius: R, minor_radius: r}
      basket: {center: [x, y, z], size: [sx, sy, sz]}

Every error names the file and the offending key.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dvstear.errors import DvstearError
from dvstear.validate import unknown_keys
from dvstear.yamlfile import safe_load

Array = NDArray[np.float64]

BUILTIN_DIR = Path(__file__).resolve().parent / "data"
#: Tasks shipped with dvstear, by name.
BUILTIN_TASKS = ("wire-chaser", "pick-and-place")
SHAPES = ("box", "cylinder", "sphere", "torus", "tube")

__all__ = [
    "BUILTIN_TASKS",
    "Marker",
    "PickAndPlace",
    "Post",
    "Primitive",
    "TaskDefinition",
    "TaskError",
    "WireChaser",
    "load_task",
    "task_from_dict",
]


class TaskError(DvstearError):
    """A task definition file is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class Marker:
    """An ArUco marker: its id and four corners (4, 3) in the task frame (TL, TR, BR, BL)."""

    id: int
    corners_s: Array

    @property
    def size_m(self) -> float:
        return float(np.mean(np.linalg.norm(np.roll(self.corners_s, -1, axis=0) - self.corners_s, axis=1)))

    @property
    def center_s(self) -> Array:
        return self.corners_s.mean(axis=0)

    @property
    def normal_s(self) -> Array:
        """Unit normal pointing out of the printed face (towards a camera that can read it)."""
        c = self.corners_s
        n = np.cross(c[1] - c[0], c[3] - c[0])
        return -n / np.linalg.norm(n)


@dataclass(frozen=True)
class Primitive:
    """A rendered part of the task: a shape, its parameters, its pose ``s_T_part`` and colour."""

    name: str
    shape: str
    params: dict[str, Any]
    s_T_part: Array
    color: tuple[float, float, float]


@dataclass(frozen=True)
class WireChaser:
    """The single-handed wire chaser: wire centre line (N, 3), wire radius, ring, marks."""

    wire_points_s: Array
    wire_radius_m: float
    ring_major_radius_m: float
    ring_minor_radius_m: float
    ring_stem_length_m: float
    marks: dict[str, float]

    @property
    def arc_length_m(self) -> Array:
        """Cumulative arc length at each wire point (N,)."""
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.wire_points_s, axis=0), axis=1))])

    def point_at(self, fraction: float) -> Array:
        """Point of the wire centre line at a fraction (0..1) of its arc length."""
        arc = self.arc_length_m
        target = np.clip(fraction, 0.0, 1.0) * arc[-1]
        return np.array([np.interp(target, arc, self.wire_points_s[:, k]) for k in range(3)])


@dataclass(frozen=True)
class Post:
    name: str
    row: str
    base_s: Array
    height_m: float
    radius_m: float

    @property
    def top_s(self) -> Array:
        return self.base_s + np.array([0.0, 0.0, self.height_m])


@dataclass(frozen=True)
class PickAndPlace:
    posts: tuple[Post, ...]
    bead_count: int
    bead_major_radius_m: float
    bead_minor_radius_m: float
    basket_center_s: Array
    basket_size_m: Array


@dataclass(frozen=True)
class TaskDefinition:
    """A training task as the pipeline and the twin use it."""

    name: str
    description: str
    source: str
    aruco_dictionary: str
    markers: dict[int, Marker]
    fiducials: dict[str, Array]
    geometry: tuple[Primitive, ...] = ()
    wire_chaser: WireChaser | None = None
    pick_and_place: PickAndPlace | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def marker_ids(self) -> list[int]:
        return sorted(self.markers)

    def marker_corners_s(self, ids: list[int] | None = None) -> Array:
        """Corners of the given (default: all) markers stacked (4 * n, 3), in id order."""
        chosen = self.marker_ids if ids is None else ids
        return np.concatenate([self.markers[i].corners_s for i in chosen])

    def aruco_dictionary_object(self) -> Any:
        import cv2

        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.aruco_dictionary))


def _err(source: str, where: str, msg: str) -> TaskError:
    return TaskError(f"{source}: {where}: {msg}")


def _vec(value: Any, n: int, source: str, where: str) -> Array:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _err(source, where, f"expected {n} numbers, got {value!r}") from None
    if arr.shape != (n,):
        raise _err(source, where, f"expected {n} numbers, got {value!r}")
    if not np.isfinite(arr).all():
        raise _err(source, where, "values must be finite")
    return arr


def _positive(value: Any, source: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value) or value <= 0:
        raise _err(source, where, f"expected a positive number (metres), got {value!r}")
    return float(value)


def _pose(value: Any, source: str, where: str) -> Array:
    out = np.eye(4)
    if value is None:
        return out
    if not isinstance(value, Mapping):
        raise _err(source, where, "pose must be a mapping with translation and rpy_deg")
    out[:3, 3] = _vec(value.get("translation", [0, 0, 0]), 3, source, f"{where}.translation")
    rpy = _vec(value.get("rpy_deg", [0, 0, 0]), 3, source, f"{where}.rpy_deg")
    out[:3, :3] = Rotation.from_euler("xyz", rpy, degrees=True).as_matrix()
    return out


def _check_marker(corners: Array, source: str, where: str) -> None:
    sides = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
    if sides.min() <= 1e-4:
        raise _err(source, where, "corners must be distinct (marker side under 0.1 mm)")
    if (sides.max() - sides.min()) > 0.02 * sides.mean():
        raise _err(source, where, f"corners do not form a square (sides {np.round(sides * 1e3, 3)} mm)")
    n = np.cross(corners[1] - corners[0], corners[3] - corners[0])
    n /= np.linalg.norm(n)
    if abs((corners[2] - corners[0]) @ n) > 0.01 * sides.mean():
        raise _err(source, where, "corners are not coplanar")
    diag = np.linalg.norm(corners[2] - corners[0]), np.linalg.norm(corners[3] - corners[1])
    if abs(diag[0] - diag[1]) > 0.02 * sides.mean():
        raise _err(source, where, "corners do not form a square (unequal diagonals: order TL, TR, BR, BL?)")


#: the keys each part of a task file may hold (a typo is an error naming the nearest one)
_KEYS: dict[str, tuple[str, ...]] = {
    "": ("name", "description", "aruco", "fiducials", "geometry", "wire_chaser", "pick_and_place"),
    "aruco": ("dictionary", "markers"),
    "marker": ("id", "corners"),
    "fiducial": ("name", "position"),
    "part": ("name", "shape", "size", "radius", "length", "major_radius", "minor_radius", "points", "pose", "color"),
    "pose": ("translation", "rpy_deg"),
    "wire_chaser": ("wire", "ring", "marks"),
    "wire": ("points", "radius"),
    "ring": ("major_radius", "minor_radius", "stem_length"),
    "marks": ("start", "half_way", "end"),
    "pick_and_place": ("posts", "beads", "basket"),
    "post": ("name", "row", "base", "height", "radius"),
    "beads": ("count", "major_radius", "minor_radius"),
    "basket": ("center", "size"),
}
#: a dry-lab task fits in a 1 m cube and its markers are 2 mm to 15 cm wide (metres)
_TASK_REACH_M = 1.0
_MARKER_SIDE_M = (0.002, 0.15)


def _keys(value: Any, kind: str, source: str, where: str) -> None:
    if isinstance(value, Mapping):
        problem = unknown_keys(value, _KEYS[kind])
        if problem:
            raise _err(source, where or "(top level)", problem)


def _check_task_keys(data: Mapping[str, Any], source: str) -> None:
    _keys(data, "", source, "")
    aruco = data.get("aruco")
    _keys(aruco, "aruco", source, "aruco")
    if isinstance(aruco, Mapping) and isinstance(aruco.get("markers"), list):
        for i, m in enumerate(aruco["markers"]):
            _keys(m, "marker", source, f"aruco.markers[{i}]")
    for i, f in enumerate(data.get("fiducials") or []):
        _keys(f, "fiducial", source, f"fiducials[{i}]")
    for i, g in enumerate(data.get("geometry") or []):
        _keys(g, "part", source, f"geometry[{i}]")
        if isinstance(g, Mapping):
            _keys(g.get("pose"), "pose", source, f"geometry[{i}].pose")
    wc = data.get("wire_chaser")
    _keys(wc, "wire_chaser", source, "wire_chaser")
    if isinstance(wc, Mapping):
        for k in ("wire", "ring", "marks"):
            _keys(wc.get(k), k, source, f"wire_chaser.{k}")
    pp = data.get("pick_and_place")
    _keys(pp, "pick_and_place", source, "pick_and_place")
    if isinstance(pp, Mapping):
        for i, p in enumerate(pp.get("posts") or []):
            _keys(p, "post", source, f"pick_and_place.posts[{i}]")
        for k in ("beads", "basket"):
            _keys(pp.get(k), k, source, f"pick_and_place.{k}")


def _check_units(markers: Mapping[int, Marker], fiducials: Mapping[str, Array], source: str) -> None:
    """Magnitudes that say the file is not in metres (the schema's unit)."""
    for mid, m in markers.items():
        side = m.size_m
        far = float(np.abs(m.corners_s).max())
        if side > _MARKER_SIDE_M[1] or far > _TASK_REACH_M:
            raise _err(
                source,
                f"aruco.markers (id {mid})",
                f"a marker {side:g} wide, {far:g} from the task origin: the task frame is in metres; "
                f"if these are millimetres, the marker is {side:g} mm = {side / 1000:g} m wide. "
                "Write the file in metres",
            )
        if side < _MARKER_SIDE_M[0]:
            raise _err(
                source,
                f"aruco.markers (id {mid})",
                f"a marker {side:g} m wide is too small to be detected: the task frame is in metres "
                f"(is this file in kilometres or scaled?)",
            )
    for name, p in fiducials.items():
        if float(np.abs(p).max()) > _TASK_REACH_M:
            raise _err(
                source, f"fiducials ({name})", f"{np.round(p, 4).tolist()} is more than 1 m away: metres, not mm?"
            )


def task_from_dict(data: Any, source: str = "<task>") -> TaskDefinition:
    """Validate a parsed task document and build the :class:`TaskDefinition`."""
    import cv2

    if not isinstance(data, Mapping):
        raise TaskError(f"{source}: a task file must be a YAML mapping")
    _check_task_keys(data, source)
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise _err(source, "name", "required, a non-empty string")
    aruco = data.get("aruco")
    if not isinstance(aruco, Mapping):
        raise _err(source, "aruco", "required: a mapping with dictionary and markers")
    dictionary = aruco.get("dictionary")
    if not isinstance(dictionary, str) or not dictionary.startswith("DICT_") or not hasattr(cv2.aruco, dictionary):
        raise _err(source, "aruco.dictionary", f"not an OpenCV predefined ArUco dictionary: {dictionary!r}")
    n_ids = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)).bytesList.shape[0]
    raw_markers = aruco.get("markers")
    if not isinstance(raw_markers, list) or not raw_markers:
        raise _err(source, "aruco.markers", "required: a non-empty list of {id, corners}")
    markers: dict[int, Marker] = {}
    for i, m in enumerate(raw_markers):
        where = f"aruco.markers[{i}]"
        if not isinstance(m, Mapping) or "id" not in m or "corners" not in m:
            raise _err(source, where, "each marker needs id and corners")
        mid = m["id"]
        if isinstance(mid, bool) or not isinstance(mid, int) or not 0 <= mid < n_ids:
            raise _err(source, f"{where}.id", f"must be an integer in [0, {n_ids}) for {dictionary}, got {mid!r}")
        if mid in markers:
            raise _err(source, f"{where}.id", f"duplicate marker id {mid}")
        try:
            corners = np.asarray(m["corners"], dtype=np.float64)
        except (TypeError, ValueError):
            raise _err(source, f"{where}.corners", "expected 4 points [x, y, z]") from None
        if corners.shape != (4, 3) or not np.isfinite(corners).all():
            raise _err(source, f"{where}.corners", f"expected 4 finite points [x, y, z], got shape {corners.shape}")
        _check_marker(corners, source, f"{where}.corners")
        markers[mid] = Marker(mid, corners)
    fiducials: dict[str, Array] = {}
    for i, f in enumerate(data.get("fiducials") or []):
        where = f"fiducials[{i}]"
        if not isinstance(f, Mapping) or "name" not in f or "position" not in f:
            raise _err(source, where, "each fiducial needs name and position")
        if str(f["name"]) in fiducials:
            raise _err(source, f"{where}.name", f"duplicate fiducial {f['name']}")
        fiducials[str(f["name"])] = _vec(f["position"], 3, source, f"{where}.position")
    geometry = []
    for i, g in enumerate(data.get("geometry") or []):
        where = f"geometry[{i}]"
        if not isinstance(g, Mapping) or "shape" not in g:
            raise _err(source, where, "each part needs a shape")
        shape = g["shape"]
        if shape not in SHAPES:
            raise _err(source, f"{where}.shape", f"must be one of {', '.join(SHAPES)}, got {shape!r}")
        params: dict[str, Any] = {}
        if shape == "box":
            params["size"] = _vec(g.get("size"), 3, source, f"{where}.size")
            if np.any(params["size"] <= 0):
                raise _err(source, f"{where}.size", "must be positive")
        elif shape == "cylinder":
            params["radius"] = _positive(g.get("radius"), source, f"{where}.radius")
            params["length"] = _positive(g.get("length"), source, f"{where}.length")
        elif shape == "sphere":
            params["radius"] = _positive(g.get("radius"), source, f"{where}.radius")
        elif shape == "torus":
            params["major_radius"] = _positive(g.get("major_radius"), source, f"{where}.major_radius")
            params["minor_radius"] = _positive(g.get("minor_radius"), source, f"{where}.minor_radius")
        else:
            pts = np.asarray(g.get("points", []), dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
                raise _err(source, f"{where}.points", "a tube needs at least 2 points [x, y, z]")
            params["points"] = pts
            params["radius"] = _positive(g.get("radius"), source, f"{where}.radius")
        color = _vec(g.get("color", [0.8, 0.8, 0.8]), 3, source, f"{where}.color")
        if np.any(color < 0) or np.any(color > 1):
            raise _err(source, f"{where}.color", "components must be in [0, 1]")
        geometry.append(
            Primitive(
                str(g.get("name", f"part{i}")),
                shape,
                params,
                _pose(g.get("pose"), source, f"{where}.pose"),
                tuple(color),
            )
        )
    wire = None
    if "wire_chaser" in data:
        wc = data["wire_chaser"]
        where = "wire_chaser"
        if not isinstance(wc, Mapping):
            raise _err(source, where, "must be a mapping with wire, ring and marks")
        w = wc.get("wire") or {}
        pts = np.asarray(w.get("points", []), dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2 or not np.isfinite(pts).all():
            raise _err(source, f"{where}.wire.points", "at least 2 finite points [x, y, z]")
        ring = wc.get("ring") or {}
        marks = wc.get("marks") or {}
        for key in ("start", "half_way", "end"):
            if key not in marks:
                raise _err(source, f"{where}.marks.{key}", "required (fraction of the wire's length)")
        mk = {k: float(v) for k, v in marks.items()}
        if not 0.0 <= mk["start"] < mk["half_way"] < mk["end"] <= 1.0:
            raise _err(source, f"{where}.marks", "need 0 <= start < half_way < end <= 1")
        wire = WireChaser(
            wire_points_s=pts,
            wire_radius_m=_positive(w.get("radius"), source, f"{where}.wire.radius"),
            ring_major_radius_m=_positive(ring.get("major_radius"), source, f"{where}.ring.major_radius"),
            ring_minor_radius_m=_positive(ring.get("minor_radius"), source, f"{where}.ring.minor_radius"),
            ring_stem_length_m=_positive(ring.get("stem_length"), source, f"{where}.ring.stem_length"),
            marks=mk,
        )
        if wire.ring_major_radius_m - wire.ring_minor_radius_m <= wire.wire_radius_m:
            raise _err(source, f"{where}.ring", "the ring's hole is not wider than the wire")
    pnp = None
    if "pick_and_place" in data:
        pp = data["pick_and_place"]
        where = "pick_and_place"
        if not isinstance(pp, Mapping):
            raise _err(source, where, "must be a mapping with posts, beads and basket")
        posts = []
        for i, p in enumerate(pp.get("posts") or []):
            pw = f"{where}.posts[{i}]"
            if not isinstance(p, Mapping) or p.get("row") not in ("front", "back"):
                raise _err(source, f"{pw}.row", "each post needs row: front or back")
            posts.append(
                Post(
                    str(p.get("name", f"post{i}")),
                    str(p["row"]),
                    _vec(p.get("base"), 3, source, f"{pw}.base"),
                    _positive(p.get("height"), source, f"{pw}.height"),
                    _positive(p.get("radius"), source, f"{pw}.radius"),
                )
            )
        if not posts:
            raise _err(source, f"{where}.posts", "at least one post")
        beads = pp.get("beads") or {}
        basket = pp.get("basket") or {}
        count = beads.get("count")
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise _err(source, f"{where}.beads.count", "a positive integer")
        pnp = PickAndPlace(
            posts=tuple(posts),
            bead_count=count,
            bead_major_radius_m=_positive(beads.get("major_radius"), source, f"{where}.beads.major_radius"),
            bead_minor_radius_m=_positive(beads.get("minor_radius"), source, f"{where}.beads.minor_radius"),
            basket_center_s=_vec(basket.get("center"), 3, source, f"{where}.basket.center"),
            basket_size_m=_vec(basket.get("size"), 3, source, f"{where}.basket.size"),
        )
        hole = pnp.bead_major_radius_m - pnp.bead_minor_radius_m
        if any(p.radius_m >= hole for p in posts):
            raise _err(source, f"{where}.beads", "the beads' hole must be wider than the posts")
    _check_units(markers, fiducials, source)
    task = TaskDefinition(
        name=name,
        description=str(data.get("description", "")),
        source=source,
        aruco_dictionary=dictionary,
        markers=markers,
        fiducials=fiducials,
        geometry=tuple(geometry),
        wire_chaser=wire,
        pick_and_place=pnp,
        raw=dict(data),
    )
    return task


def load_task(spec: str | os.PathLike[str]) -> TaskDefinition:
    """Load a task by built-in name (``wire-chaser``, ``pick-and-place``) or by path to a YAML file."""
    text = os.fspath(spec)
    path = Path(text)
    if not path.is_file():
        builtin = BUILTIN_DIR / f"{text}.yaml"
        if builtin.is_file():
            path = builtin
        elif os.sep in text or text.endswith((".yaml", ".yml")):
            raise TaskError(f"{text}: file not found")
        else:
            raise TaskError(f'unknown task "{text}": not a file and not a built-in task ({", ".join(BUILTIN_TASKS)})')
    try:
        data = safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "parse error"
        raise TaskError(f"{path}: not valid YAML ({where}: {getattr(exc, 'problem', exc)})") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise TaskError(f"{path}: cannot read ({exc})") from exc
    return task_from_dict(data, source=str(path))
