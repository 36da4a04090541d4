"""The README is a contract: every command it shows parses, the quick ones run on the twin.

Every ``dvstear ...`` line in the README's ``sh`` blocks is parsed by the real parser (a flag that
does not exist, a choice that is not one, a missing required option fails the suite), once as
written without its ``[optional]`` parts and once with each of them. The quick ones (:data:`RUN`)
run as shown, in a folder laid out as the README assumes (``rig/``, ``run1.mcap``, ``pairs.csv``,
...), on the demo's rig and recording. And the other way round: every command the parser has is
shown in the README.
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest

from dvstear.cli.main import _join_negative_values, build_parser, main
from tests.conftest import write_hand_eye_pairs

README = Path(__file__).resolve().parents[2] / "README.md"
MAKEFILE = README.parent / "Makefile"


def readme_commands() -> list[tuple[int, str]]:
    """``(line number, command)`` of every line of an ``sh`` block, comments removed, continuation
    lines joined."""
    out: list[tuple[int, str]] = []
    block = False
    for k, line in enumerate(README.read_text().splitlines(), start=1):
        if line.startswith("```"):
            block = line.strip() == "```sh" and not block
            continue
        if not block:
            continue
        cmd = " ".join(shlex.split(line, comments=True))  # '#' inside quotes stays
        if cmd:
            out.append((k, line.split(" #")[0].strip() if "#" in line else line.strip()))
    return out


def _alternatives(text: str) -> tuple[str, str]:
    """The command without its ``[optional]`` parts, and with all of them (``a|b|c``: the first)."""
    bare = re.sub(r"\s*\[[^\]]*\]", "", text)
    full = re.sub(r"\[([^\]]*)\]", lambda m: m.group(1).split("|")[0], text)
    full = re.sub(r"(\S+)\|\S+", r"\1", full) if "[" in text else full
    return bare, full


def dvstear_commands() -> list[tuple[int, str]]:
    return [(k, c) for k, c in readme_commands() if c.startswith("dvstear ")]


def _argv(command: str) -> list[str]:
    return _join_negative_values(shlex.split(command)[1:])


def _subcommands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    found: list[tuple[str, ...]] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found.append((*prefix, name))
                found += _subcommands(sub, (*prefix, name))
    return found


def test_the_readme_shows_commands():
    cmds = dvstear_commands()
    assert len(cmds) > 60, f"only {len(cmds)} dvstear commands found in {README}: the parser of this test is broken"


@pytest.mark.parametrize(("line", "command"), dvstear_commands(), ids=lambda v: str(v)[:60])
def test_every_readme_command_parses(line, command):
    parser = build_parser()
    for form in dict.fromkeys(_alternatives(command)):
        try:
            args = parser.parse_args(_argv(form))
        except SystemExit as exc:
            pytest.fail(f"README.md:{line}: `{form}` does not parse (exit {exc.code})")
        assert callable(getattr(args, "func", None)), f"README.md:{line}: `{form}` names no command"


def test_every_command_is_in_the_readme():
    shown = {tuple(_argv(c)[:3]) for _, c in dvstear_commands()}
    words = " ".join(c for _, c in dvstear_commands())
    missing = []
    for path in _subcommands(build_parser()):
        if not any(s[: len(path)] == path for s in shown) and f"dvstear {' '.join(path)}" not in words:
            missing.append(" ".join(path))
    assert not missing, f"commands the parser has that the README never shows: {missing}"


def test_make_targets_in_the_readme_exist():
    targets = set(re.findall(r"^([a-z][\w-]*):", MAKEFILE.read_text(), flags=re.MULTILINE))
    for line, cmd in readme_commands():
        for m in re.finditer(r"(?:^|;|&)\s*make\s+([a-z][\w-]*)", cmd):
            assert m.group(1) in targets, f"README.md:{line}: `make {m.group(1)}` is no target of the Makefile"


#: README commands that run as shown (their line's text, exactly), in the folder :func:`readme_dir`
#: makes; the others are parsed only (they drive a robot, render minutes of video or run the study)
RUN = [
    "dvstear kinematics arms",
    "dvstear sim snapshot --task pick-and-place --setup B --out snap/ [--time 12.5] [--resolution 1280x720]",
    "dvstear kinematics fk --arm psm-si --joints 0,0,0.1,0,0,0",
    "dvstear kinematics fk --arm /path/to/share/arm/PSM1.json --joints-file joints.csv --json",
    "dvstear kinematics fk --arm suj-si --suj-arm PSM1 --joints 0.2,-0.3,-1.3,-1.1",
    "dvstear kinematics ik --arm psm-si --pose 0,0,-0.0935,0.7071068,0.7071068,0,0",
    "dvstear calibrate hand-eye --pairs pairs.csv [--eye-to-hand] --json",
    "dvstear calibrate hand-eye --pairs pairs.csv --rig rig/ --eye left",
    "dvstear calibrate api --points points.csv --json",
    "dvstear calibrate api --points points.csv --rig rig/ --psm PSM1 --eye left",
    "dvstear register --task wire-chaser --camera rig/left.yaml --images 'frame*.png' --json",
    "dvstear eval ghost --rig d/rig --recording d/expert [--setup B] [--correction rigid|pose|none] [--quick] --json",
    "dvstear eval ghost --rig d/rig --recording d/expert --as-recorded [--quick] --json",
    "dvstear info run1.mcap",
    "dvstear export csv run1.mcap",
    "dvstear repair bad.mcap fixed.mcap",
    "dvstear study init study/ --participants 24 --seed 7",
    "dvstear study status study/ [--participant P07] [--json]",
]

#: run without their [optional] parts only (pairs.csv is eye in hand: --eye-to-hand is refused on it)
BARE_ONLY = {"dvstear calibrate hand-eye --pairs pairs.csv [--eye-to-hand] --json"}
#: run with all their [optional] parts only (without --quick: minutes)
FULL_ONLY = {c for c in RUN if c.startswith("dvstear eval ghost")}


@pytest.fixture(scope="module")
def readme_dir(demo_quick, tmp_path_factory):
    """A folder as the README's commands expect it: the demo's rig as ``rig/``, its recording as
    ``run1.mcap`` (and a truncated copy as ``bad.mcap``), ``pairs.csv``, ``points.csv``,
    ``joints.csv`` (dVRK 2.2's ``outer_*`` names), the twin's left image at three moments as ``frame*.png``, and
    ``/path/to/share`` replaced by the packaged dVRK share."""
    _, demo = demo_quick
    d = tmp_path_factory.mktemp("readme")
    shutil.copytree(demo / "rig", d / "rig")
    (d / "d").symlink_to(demo)  # `dvstear demo --quick --out d/`
    rec = demo / "expert" / "expert.mcap"
    shutil.copy(rec, d / "run1.mcap")
    raw = rec.read_bytes()
    (d / "bad.mcap").write_bytes(raw[: int(len(raw) * 0.6)])
    # the endoscope's left image at three moments a tenth of a second apart (the twin, seed 0 as the demo's)
    for k, t in enumerate(("2.0", "2.1", "2.2")):
        snap = d / f"snap{k}"
        assert (
            main(
                ["sim", "snapshot", "--task", "wire-chaser", "--out", str(snap), "--time", t, "--resolution", "640x360"]
            )
            == 0
        )
        shutil.copy(snap / "left.png", d / f"frame{k:02d}.png")
    rng = np.random.default_rng(3)
    from dvstear.calibration.rig import Rig

    # eye-in-hand pairs with the demo rig's own hand-eye
    write_hand_eye_pairs(d / "pairs.csv", rng, Rig(d / "rig").ecm_T_c("left"), n=15)
    # touches: reported points and the same points 3 mm / 1 deg off (the setup joints' error)
    from scipy.spatial.transform import Rotation

    reported = rng.uniform([-0.05, -0.05, -0.15], [0.05, 0.05, -0.08], size=(12, 3))
    R = Rotation.from_euler("xyz", [0.6, -0.8, 0.4], degrees=True).as_matrix()
    actual = reported @ R.T + np.array([0.003, -0.002, 0.001])
    rows = ["reported_x,reported_y,reported_z,actual_x,actual_y,actual_z,set"]
    rows += [
        ",".join(f"{v:.6f}" for v in (*r, *a)) + f",{'fit' if k < 8 else 'test'}"
        for k, (r, a) in enumerate(zip(reported, actual, strict=True))
    ]
    (d / "points.csv").write_text("\n".join(rows) + "\n")
    from dvstear.kinematics.config import PACKAGED_SHARE

    # a lab's share folder: the dVRK's arm file for PSM1 beside its kinematic and tool files
    shutil.copytree(PACKAGED_SHARE, d / "share")
    shutil.copy(
        d / "share" / "arm" / "PSM_Si_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_420006.json", d / "share" / "arm" / "PSM1.json"
    )
    names = ["outer_yaw", "outer_pitch", "outer_insertion", "outer_roll", "outer_wrist_pitch", "outer_wrist_yaw"]
    (d / "joints.csv").write_text(",".join(names) + "\n0,0,0.1,0,0,0\n0.2,-0.1,0.12,0.3,0.1,-0.2\n")
    return d


def _run_form(command: str, d: Path) -> str:
    return command.replace("/path/to/share", str(d / "share"))


@pytest.mark.slow
@pytest.mark.xdist_group("demo-quick")
@pytest.mark.parametrize("command", RUN, ids=lambda c: c[8:60])
def test_readme_command_runs_as_shown(command, readme_dir, monkeypatch, capsys):
    lines = {c for _, c in dvstear_commands()}
    assert command in lines, f"`{command}` is no longer in the README: update RUN"
    monkeypatch.chdir(readme_dir)
    forms = _alternatives(_run_form(command, readme_dir))
    forms = forms[:1] if command in BARE_ONLY else forms[1:] if command in FULL_ONLY else forms
    for form in dict.fromkeys(forms):
        rc = main(shlex.split(form)[1:])
        out = capsys.readouterr()
        assert rc == 0, f"`{form}` exited {rc}:\n{out.err[-2000:]}"
        if "--json" in form.split():  # one document, or one per line (fk --joints-file)
            for text in out.out.splitlines() if "--joints-file" in form else [out.out]:
                json.loads(text)
