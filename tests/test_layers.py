"""The layers of dvstear: no import runs upward (docs/architecture.md).

Every ``import dvstear...`` in ``src/`` (at module level or inside a function; those under
``if TYPE_CHECKING:`` are for annotations only and do not count) goes from a package to one in a
lower layer, or stays in its package. The imports that still run upward are listed in
:data:`KNOWN_UPWARD` with what would remove them; a new one fails this test, and so does a listed
one that is gone (the list shrinks as they are fixed).
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "dvstear"

#: lowest first; a package may import its own modules and any package of a lower layer
LAYERS: list[set[str]] = [
    {"errors"},
    {"dvstear", "validate", "signals", "parallel", "yamlfile"},
    {"geometry"},
    {"kinematics", "camera", "tasks"},
    {"chain"},
    {"sources", "render"},
    {"registration"},
    {"calibration"},
    {"recording"},
    {"playback"},
    {"sim"},
    {"backends"},  # the sources' factory: above every backend (the twin, ROS, recordings)
    {"eval", "study"},
    {"app"},
    {"cli"},
]

#: the upward imports left (module -> module), each with what would remove it: none (the twin's
#: oracle calibration and its collision circuit come with its ``Sources``, from ``backends``)
KNOWN_UPWARD: set[tuple[str, str]] = set()


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "dvstear"


def _layer(package: str) -> int:
    for k, layer in enumerate(LAYERS):
        if package in layer:
            return k
    raise AssertionError(f"package {package!r} is in no layer of tests/test_layers.py: add it")


def _type_checking_blocks(tree: ast.AST) -> set[int]:
    ids: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            ids |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return ids


def import_edges(src: Path = SRC) -> set[tuple[str, str]]:
    edges: set[tuple[str, str]] = set()
    for f in src.rglob("*.py"):
        module = ".".join(f.relative_to(src.parent).with_suffix("").parts).removesuffix(".__init__")
        tree = ast.parse(f.read_text(encoding="utf-8"))
        skip = _type_checking_blocks(tree)
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("dvstear"):
                edges.add((module, node.module))
            elif isinstance(node, ast.Import):
                edges |= {(module, a.name) for a in node.names if a.name.startswith("dvstear")}
    return edges


def upward(edges: set[tuple[str, str]]) -> set[tuple[str, str]]:
    return {(a, b) for a, b in edges if _package(a) != _package(b) and _layer(_package(b)) >= _layer(_package(a))}


def test_no_import_runs_upward():
    found = upward(import_edges())
    new = sorted(found - KNOWN_UPWARD)
    assert not new, "imports that run upward (or across one layer): " + "; ".join(f"{a} -> {b}" for a, b in new)
    gone = sorted(KNOWN_UPWARD - found)
    assert not gone, f"no longer imported, remove from KNOWN_UPWARD: {gone}"


def test_the_check_sees_an_upward_import(tmp_path):
    """A deliberately added upward import (geometry importing the recorder) is found."""
    pkg = tmp_path / "dvstear"
    (pkg / "geometry").mkdir(parents=True)
    (pkg / "geometry" / "bad.py").write_text("from dvstear.recording.recorder import Recorder\n")
    (pkg / "geometry" / "fine.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from dvstear.sim.twin import DVRKTwin\n"
    )
    assert upward(import_edges(pkg)) == {("dvstear.geometry.bad", "dvstear.recording.recorder")}


def test_no_two_modules_import_each_other():
    """Within a package too: a module pair that imports each other (lazily or not) is one room in two
    files; annotations (``TYPE_CHECKING``) aside."""
    edges = import_edges()
    pairs = sorted({tuple(sorted((a, b))) for a, b in edges if (b, a) in edges and a != b})
    # a package's __init__ importing its modules, which import a sibling through the package, is no room
    pairs = [(a, b) for a, b in pairs if not (b.startswith(a + ".") or a.startswith(b + "."))]
    assert not pairs, f"modules importing each other: {pairs}"
