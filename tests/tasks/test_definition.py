"""Task definition files: the built-in tasks load; malformed files fail naming file and key."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from dvstear.tasks import BUILTIN_TASKS, TaskError, load_task, task_from_dict
from dvstear.tasks.definition import BUILTIN_DIR


@pytest.mark.parametrize("name", BUILTIN_TASKS)
def test_builtin_tasks(name):
    task = load_task(name)
    assert task.name == name and task.aruco_dictionary == "DICT_4X4_50"
    assert len(task.markers) >= 6
    heights = {round(float(m.center_s[2]), 4) for m in task.markers.values()}
    assert len(heights) >= 4  # markers at different heights: PnP cannot flip
    for m in task.markers.values():
        np.testing.assert_allclose(m.normal_s, [0, 0, 1], atol=1e-9)  # printed face up
        assert 0.008 <= m.size_m <= 0.012
    assert len(task.fiducials) == 4 * len(task.markers) >= 16  # 8 to fit, 8 to test (paper)
    if name == "wire-chaser":
        wc = task.wire_chaser
        assert wc is not None and 0.09 < wc.arc_length_m[-1] < 0.15
        assert set(wc.marks) >= {"start", "half_way", "end"}
    else:
        pp = task.pick_and_place
        assert pp is not None and pp.bead_count == 10
        rows = [p.row for p in pp.posts]
        assert rows.count("front") == 6 and rows.count("back") == 4


def _raw(name="wire-chaser"):
    return yaml.safe_load((BUILTIN_DIR / f"{name}.yaml").read_text())


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda d: d.pop("name"), "name: required"),
        (lambda d: d["aruco"].update(dictionary="DICT_NOPE"), "aruco.dictionary: not an OpenCV"),
        (lambda d: d["aruco"]["markers"][1].update(id=d["aruco"]["markers"][0]["id"]), "duplicate marker id"),
        (lambda d: d["aruco"]["markers"][0].update(id=999), r"aruco.markers\[0\].id: must be an integer in \[0, 50\)"),
        (lambda d: d["aruco"]["markers"][0]["corners"].pop(), "expected 4 finite points"),
        (lambda d: d["aruco"]["markers"][0]["corners"][2].__setitem__(0, 0.5), "do not form a square|not coplanar"),
        (
            lambda d: d["aruco"]["markers"][0].update(
                corners=[d["aruco"]["markers"][0]["corners"][i] for i in (0, 2, 1, 3)]
            ),
            "square",
        ),
        (lambda d: d["geometry"][0].update(shape="cone"), r"geometry\[0\].shape: must be one of"),
        (lambda d: d["geometry"][0].update(size=[0.1, -0.1, 0.1]), "must be positive"),
        (lambda d: d["wire_chaser"]["marks"].pop("half_way"), "marks.half_way: required"),
        (lambda d: d["wire_chaser"]["ring"].update(major_radius=0.001), "hole is not wider than the wire"),
    ],
)
def test_validation_errors(mutate, match):
    data = copy.deepcopy(_raw())
    mutate(data)
    with pytest.raises(TaskError, match=match):
        task_from_dict(data, source="my-task.yaml")


def test_file_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\naruco: [unclosed\n")
    with pytest.raises(TaskError, match=r"bad\.yaml: not valid YAML \(line"):
        load_task(bad)
    with pytest.raises(TaskError, match="unknown task"):
        load_task("ring-toss")
    with pytest.raises(TaskError, match="file not found"):
        load_task(tmp_path / "missing.yaml")
    pnp = copy.deepcopy(_raw("pick-and-place"))
    pnp["pick_and_place"]["posts"][0]["radius"] = 0.01
    with pytest.raises(TaskError, match="wider than the posts"):
        task_from_dict(pnp, "p.yaml")


def test_a_lab_task_file(tmp_path):
    """A minimal task of a lab's own: one raised marker and nothing else."""
    doc = {
        "name": "my-board",
        "aruco": {
            "dictionary": "DICT_5X5_100",
            "markers": [{"id": 7, "corners": [[0, 0.02, 0.01], [0.02, 0.02, 0.01], [0.02, 0, 0.01], [0, 0, 0.01]]}],
        },
    }
    path = tmp_path / "my-board.yaml"
    path.write_text(yaml.safe_dump(doc))
    task = load_task(path)
    assert task.marker_ids == [7] and task.fiducials == {} and task.geometry == ()
    np.testing.assert_allclose(task.marker_corners_s()[0], [0, 0.02, 0.01])
