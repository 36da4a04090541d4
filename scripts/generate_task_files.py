#!/usr/bin/env python3
"""Write the built-in task definition files (src/dvstear/tasks/data/*.yaml).

The files are the source of truth that dvstear reads; this script documents how their numbers
were made (marker corners from block positions and heights, the wire as a smooth curve) and is
a template for labs describing their own tasks. Run: .venv/bin/python scripts/generate_task_files.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

OUT = Path(__file__).resolve().parents[1] / "src" / "dvstear" / "tasks" / "data"
BASE_COLOR = [0.78, 0.80, 0.84]
BLOCK_COLOR = [0.93, 0.93, 0.91]


def r(x):
    return [round(float(v), 6) for v in x]


def marker(mid: int, center_xy, height: float, size: float) -> dict:
    cx, cy = center_xy
    a = size / 2
    # OpenCV corner order as seen from above, marker "up" towards +y (away from the surgeon)
    corners = [[cx - a, cy + a, height], [cx + a, cy + a, height], [cx + a, cy - a, height], [cx - a, cy - a, height]]
    return {"id": mid, "corners": [r(c) for c in corners]}


def block(name: str, center_xy, height: float, size: float) -> dict | None:
    if height <= 0:
        return None
    side = size * 1.5  # white quiet zone around the printed marker
    return {
        "name": name,
        "shape": "box",
        "size": r([side, side, height]),
        "pose": {"translation": r([center_xy[0], center_xy[1], height / 2]), "rpy_deg": [0, 0, 0]},
        "color": BLOCK_COLOR,
    }


def markers_and_blocks(layout, first_id: int, size: float):
    markers, blocks = [], []
    for i, (xy, h) in enumerate(layout):
        markers.append(marker(first_id + i, xy, h, size))
        b = block(f"marker_block_{first_id + i}", xy, h, size)
        if b:
            blocks.append(b)
    fiducials = [{"name": f"m{m['id']}_c{k}", "position": list(c)} for m in markers for k, c in enumerate(m["corners"])]
    return markers, blocks, fiducials


def catmull_rom(points: np.ndarray, n: int) -> np.ndarray:
    p = np.vstack([points[0], points, points[-1]])
    out = []
    for i in range(1, len(p) - 2):
        for t in np.linspace(0, 1, n, endpoint=False):
            t2, t3 = t * t, t * t * t
            out.append(
                0.5
                * (
                    (2 * p[i])
                    + (-p[i - 1] + p[i + 1]) * t
                    + (2 * p[i - 1] - 5 * p[i] + 4 * p[i + 1] - p[i + 2]) * t2
                    + (-p[i - 1] + 3 * p[i] - 3 * p[i + 1] + p[i + 2]) * t3
                )
            )
    out.append(points[-1])
    return np.array(out)


def wire_chaser() -> dict:
    size = 0.010
    layout = [
        ((-0.048, -0.028), 0.0),
        ((0.048, -0.028), 0.004),
        ((-0.048, 0.028), 0.012),
        ((0.048, 0.028), 0.008),
        ((0.0, 0.034), 0.016),
        ((0.0, -0.036), 0.002),
    ]
    markers, blocks, fiducials = markers_and_blocks(layout, 0, size)
    control = np.array(
        [
            [-0.042, -0.004, 0.022],
            [-0.028, -0.012, 0.027],
            [-0.014, -0.006, 0.031],
            [0.000, 0.008, 0.029],
            [0.014, 0.012, 0.033],
            [0.028, 0.004, 0.028],
            [0.042, -0.006, 0.022],
        ]
    )
    wire = catmull_rom(control, 12)
    geometry = [
        {
            "name": "base",
            "shape": "box",
            "size": [0.124, 0.090, 0.006],
            "pose": {"translation": [0, 0, -0.003], "rpy_deg": [0, 0, 0]},
            "color": BASE_COLOR,
        },
        *blocks,
        {
            "name": "wire_post_start",
            "shape": "cylinder",
            "radius": 0.0025,
            "length": 0.022,
            "pose": {"translation": r(control[0] * [1, 1, 0]), "rpy_deg": [0, 0, 0]},
            "color": [0.25, 0.25, 0.28],
        },
        {
            "name": "wire_post_end",
            "shape": "cylinder",
            "radius": 0.0025,
            "length": 0.022,
            "pose": {"translation": r(control[-1] * [1, 1, 0]), "rpy_deg": [0, 0, 0]},
            "color": [0.25, 0.25, 0.28],
        },
    ]
    return {
        "name": "wire-chaser",
        "description": "Single-handed wire chaser: move the ring along the wire from start to end without touching it.",
        "aruco": {"dictionary": "DICT_4X4_50", "markers": markers},
        "fiducials": fiducials,
        "geometry": geometry,
        "wire_chaser": {
            "wire": {"points": [r(p) for p in wire], "radius": 0.00075},
            "ring": {"major_radius": 0.004, "minor_radius": 0.0006, "stem_length": 0.008},
            "marks": {"start": 0.06, "half_way": 0.5, "end": 0.94},
        },
    }


def pick_and_place() -> dict:
    size = 0.009
    layout = [
        ((-0.048, -0.026), 0.0),
        ((0.048, -0.026), 0.005),
        ((-0.048, 0.026), 0.010),
        ((0.048, 0.026), 0.003),
        ((-0.016, 0.034), 0.014),
        ((0.016, 0.034), 0.007),
    ]
    markers, blocks, fiducials = markers_and_blocks(layout, 10, size)
    posts = []
    for i, x in enumerate(np.linspace(-0.030, 0.030, 6)):
        posts.append(
            {"name": f"F{i + 1}", "row": "front", "base": r([x, -0.004, 0.0]), "height": 0.012, "radius": 0.001}
        )
    for i, x in enumerate(np.linspace(-0.018, 0.018, 4)):
        posts.append({"name": f"B{i + 1}", "row": "back", "base": r([x, 0.016, 0.0]), "height": 0.018, "radius": 0.001})
    basket = {"center": [0.0, -0.026, 0.0], "size": [0.044, 0.017, 0.005]}
    bx, by, bz = basket["size"]
    cx, cy, _ = basket["center"]
    wall = 0.001
    geometry = [
        {
            "name": "base",
            "shape": "box",
            "size": [0.124, 0.086, 0.006],
            "pose": {"translation": [0, 0, -0.003], "rpy_deg": [0, 0, 0]},
            "color": BASE_COLOR,
        },
        *blocks,
        {
            "name": "basket_floor",
            "shape": "box",
            "size": [bx, by, wall],
            "pose": {"translation": [cx, cy, wall / 2]},
            "color": [0.20, 0.45, 0.75],
        },
        {
            "name": "basket_front",
            "shape": "box",
            "size": [bx, wall, bz],
            "pose": {"translation": r([cx, cy - by / 2, bz / 2])},
            "color": [0.20, 0.45, 0.75],
        },
        {
            "name": "basket_back",
            "shape": "box",
            "size": [bx, wall, bz],
            "pose": {"translation": r([cx, cy + by / 2, bz / 2])},
            "color": [0.20, 0.45, 0.75],
        },
        {
            "name": "basket_left",
            "shape": "box",
            "size": [wall, by, bz],
            "pose": {"translation": r([cx - bx / 2, cy, bz / 2])},
            "color": [0.20, 0.45, 0.75],
        },
        {
            "name": "basket_right",
            "shape": "box",
            "size": [wall, by, bz],
            "pose": {"translation": r([cx + bx / 2, cy, bz / 2])},
            "color": [0.20, 0.45, 0.75],
        },
    ]
    for p in posts:
        geometry.append(
            {
                "name": f"post_{p['name']}",
                "shape": "cylinder",
                "radius": p["radius"],
                "length": p["height"],
                "pose": {"translation": p["base"]},
                "color": [0.92, 0.92, 0.95],
            }
        )
    return {
        "name": "pick-and-place",
        "description": "Pick beads from the basket and place one on each of 10 posts (6 front, 4 back), both hands.",
        "aruco": {"dictionary": "DICT_4X4_50", "markers": markers},
        "fiducials": fiducials,
        "geometry": geometry,
        "pick_and_place": {
            "posts": posts,
            "beads": {"count": 10, "major_radius": 0.0024, "minor_radius": 0.0009},
            "basket": basket,
        },
    }


class _NoAliases(yaml.SafeDumper):
    def ignore_aliases(self, data):
        return True


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for task in (wire_chaser(), pick_and_place()):
        header = (
            f"# dvstear task definition: {task['name']}\n# Schema: see dvstear.tasks.definition (metres, task frame: "
            "z up, x right, y away from the surgeon).\n# Generated by scripts/generate_task_files.py.\n"
        )
        text = yaml.dump(task, Dumper=_NoAliases, sort_keys=False, default_flow_style=None, width=110)
        (OUT / f"{task['name']}.yaml").write_text(header + text)
        print(f"wrote {OUT / (task['name'] + '.yaml')}")


if __name__ == "__main__":
    main()
