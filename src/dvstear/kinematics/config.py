"""Loading the dVRK's arm, kinematic, tool and setup-joint files.

Files are resolved the way the console resolves them: an arm file (``arm/PSM_....json``) names a
kinematic file (``"kinematic": "kinematic/PSM_Si.json"``) relative to the configuration search
path, and a tool (``"tool": "LARGE_NEEDLE_DRIVER:420006[1]"``) that is looked up by model, name and
version in ``tool/index.json``. The search path is: the folder of the arm file, its parent (the
``share/`` folder when the file sits in ``share/arm/``), any folders the caller adds, then the copy
of the defaults shipped inside this package (so users without the dVRK source tree can run).

An arm can be named by a path, by the stem of a packaged arm file
(``PSM_Si_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_420006``) or by a short alias (``psm-si``); see
:data:`ARM_ALIASES`.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dvstear.errors import ConfigError
from dvstear.geometry.transforms import check_transform, transform_from_rotation_translation
from dvstear.kinematics.arms import (
    ENDOSCOPE_TILT_RAD,
    ECMKinematics,
    PSMKinematics,
    SUJArm,
    SUJKinematics,
    ToolDescription,
    endoscope_tip_offset,
)
from dvstear.kinematics.dh import DHChain, DHLink, link_from_config
from dvstear.kinematics.jsonc import load_jsonc

PathLike = str | os.PathLike[str]

#: The configuration files shipped with dvstear (same layout as the dVRK's ``share/``).
PACKAGED_SHARE = Path(__file__).resolve().parent / "share"

#: Short names for the packaged arm and setup-joint files.
ARM_ALIASES: dict[str, str] = {
    "psm-si": "PSM_Si_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_420006",
    "psm-classic": "PSM_KIN_SIMULATED_LARGE_NEEDLE_DRIVER_400006",
    "ecm-si": "ECM_Si_KIN_SIMULATED_HD_STRAIGHT",
    "ecm-si-up": "ECM_Si_KIN_SIMULATED_HD_UP",
    "ecm-si-down": "ECM_Si_KIN_SIMULATED_HD_DOWN",
    "ecm-classic": "ECM_KIN_SIMULATED_STRAIGHT",
    "ecm-classic-up": "ECM_KIN_SIMULATED_UP",
    "ecm-classic-down": "ECM_KIN_SIMULATED_DOWN",
    "suj-si": "suj-si-simulated",
    "suj-classic": "suj-simulated",
    "suj-fixed": "suj-fixed-simulated",
}

_TOOL_KEY = re.compile(r"^(?P<name>[A-Za-z0-9_\-]+):(?P<model>[0-9]+)(\[(?P<version>[0-9]+)\])?$")

__all__ = [
    "ARM_ALIASES",
    "PACKAGED_SHARE",
    "console_serials",
    "find_arm_file",
    "load_arm",
    "load_ecm",
    "load_psm",
    "load_suj",
    "load_tool",
    "packaged_arm_names",
]


def packaged_arm_names() -> list[str]:
    """Stems of the arm and SUJ files shipped in the package."""
    return sorted(p.stem for p in (PACKAGED_SHARE / "arm").glob("*.json"))


def find_arm_file(spec: PathLike) -> Path:
    """Resolve an arm given as a path, a packaged file stem or an alias."""
    text = os.fspath(spec)
    candidate = Path(text).expanduser()
    if candidate.is_file():
        return candidate
    stem = ARM_ALIASES.get(text.lower(), text)
    stem = stem[:-5] if stem.endswith(".json") else stem
    packaged = PACKAGED_SHARE / "arm" / f"{stem}.json"
    if packaged.is_file():
        return packaged
    if os.sep in text or text.endswith(".json"):
        raise ConfigError(f"{text}: file not found")
    names = ", ".join(sorted(ARM_ALIASES) + packaged_arm_names())
    raise ConfigError(f'unknown arm "{text}": not a file, a packaged arm or an alias ({names})')


def _search_roots(arm_file: Path, extra: Sequence[PathLike] = ()) -> list[Path]:
    roots = [arm_file.parent, arm_file.parent.parent, *(Path(p) for p in extra), PACKAGED_SHARE]
    seen: list[Path] = []
    for root in roots:
        if root not in seen:
            seen.append(root)
    return seen


def _resolve(relative: str, roots: Sequence[Path], source: Path, what: str) -> Path:
    for root in roots:
        candidate = root / relative
        if candidate.is_file():
            return candidate
    tried = ", ".join(str(r) for r in roots)
    raise ConfigError(f'{source}: {what} file "{relative}" not found (searched {tried})')


def _links(data: Mapping[str, Any], source: str) -> list[DHLink]:
    dh = data.get("DH")
    if not isinstance(dh, Mapping):
        raise ConfigError(f'{source}: missing "DH" object')
    raw = dh.get("joints", dh.get("links"))
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f'{source}: "DH" must have a non-empty "joints" (or "links") list')
    convention = dh.get("convention")
    return [
        link_from_config(item, f"{source}, DH joint {i + 1}", f"joint{i + 1}", convention) for i, item in enumerate(raw)
    ]


def _matrix(value: Any, source: str, what: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f'{source}: "{what}" is not a matrix of numbers') from exc
    if arr.shape != (4, 4):
        raise ConfigError(f'{source}: "{what}" must be a 4x4 matrix, got shape {arr.shape}')
    try:
        return check_transform(arr, tol=1e-3, name=what)
    except Exception as exc:
        raise ConfigError(f'{source}: "{what}": {exc}') from exc


def _frame(value: Any, source: str, what: str) -> np.ndarray:
    """A ``{"Translation": [3], "Rotation": [[3x3]]}`` object as in the SUJ files."""
    if not isinstance(value, Mapping) or "Translation" not in value or "Rotation" not in value:
        raise ConfigError(f'{source}: "{what}" must have "Translation" and "Rotation"')
    try:
        rot = np.array(value["Rotation"], dtype=np.float64)
        trans = np.array(value["Translation"], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f'{source}: "{what}" is not made of numbers') from exc
    if rot.shape != (3, 3) or trans.shape != (3,):
        raise ConfigError(f'{source}: "{what}" needs a 3x3 Rotation and 3 Translation values')
    return _matrix(transform_from_rotation_translation(rot, trans), source, what)


def load_tool(key: str, roots: Sequence[Path], source: Path) -> ToolDescription:
    """Resolve a tool key (``NAME:MODEL[VERSION]``) through ``tool/index.json`` and load it."""
    match = _TOOL_KEY.match(key.strip())
    if not match:
        raise ConfigError(f'{source}: tool "{key}" is not of the form NAME:MODEL or NAME:MODEL[VERSION]')
    name, model = match["name"], match["model"]
    version = int(match["version"]) if match["version"] else None
    index_file = _resolve("tool/index.json", roots, source, "tool index")
    index = load_jsonc(index_file)
    entries = index.get("instruments")
    if not isinstance(entries, list):
        raise ConfigError(f'{index_file}: missing "instruments" list')
    found = []
    for entry in entries:
        if not isinstance(entry, Mapping) or str(entry.get("model")) != model:
            continue
        if name not in entry.get("names", []):
            continue
        vmin, vmax = entry.get("version_min"), entry.get("version_max")
        if version is not None and ((vmin is not None and version < vmin) or (vmax is not None and version > vmax)):
            continue
        found.append(entry)
    if not found:
        raise ConfigError(f'{source}: tool "{key}" is not listed in {index_file}')
    entry = found[0]  # without a version the console takes the first (non-geared) entry too
    tool_file = _resolve(f"tool/{entry['file']}", roots, source, "tool")
    data = load_jsonc(tool_file)
    src = str(tool_file)
    links = _links(data, src)
    tooltip = _matrix(data["tooltip_offset"], src, "tooltip_offset") if "tooltip_offset" in data else np.eye(4)
    jaw = data.get("jaw")
    jaw_limits = None
    if isinstance(jaw, Mapping) and "qmin" in jaw and "qmax" in jaw:
        jaw_limits = (float(jaw["qmin"]), float(jaw["qmax"]))
    return ToolDescription(
        key=key,
        name=name,
        model=model,
        version=version,
        description=str(entry.get("description", name)),
        generation=str(entry.get("generation", "")),
        source=src,
        links=tuple(links),
        tooltip_offset=tooltip,
        jaw_limits=jaw_limits,
    )


def _arm_data(spec: PathLike) -> tuple[Path, dict[str, Any]]:
    path = find_arm_file(spec)
    return path, load_jsonc(path)


def load_psm(
    spec: PathLike,
    tool: str | None = None,
    share: Sequence[PathLike] = (),
    name: str = "PSM",
) -> PSMKinematics:
    """Load a PSM arm file, its kinematic file and its instrument.

    ``tool`` overrides the file's tool (needed when the file uses automatic tool detection).
    """
    path, data = _arm_data(spec)
    roots = _search_roots(path, share)
    if "kinematic" not in data:
        raise ConfigError(f'{path}: missing "kinematic" (not a PSM arm file?)')
    kin_file = _resolve(str(data["kinematic"]), roots, path, "kinematic")
    arm_links = _links(load_jsonc(kin_file), str(kin_file))
    tool_key = tool or data.get("tool")
    if not tool_key:
        detection = data.get("tool_detection", "AUTOMATIC")
        raise ConfigError(
            f'{path}: no "tool" given (tool_detection is {detection}); '
            "name the instrument, e.g. LARGE_NEEDLE_DRIVER:420006"
        )
    tool_desc = load_tool(str(tool_key), roots, path)
    return PSMKinematics(
        name=name,
        generation=str(data.get("generation", "Classic")),
        source=str(path),
        chain=DHChain([*arm_links, *tool_desc.links]),
        tool=tool_desc,
    )


def load_ecm(
    spec: PathLike, endoscope: str | None = None, share: Sequence[PathLike] = (), name: str = "ECM"
) -> ECMKinematics:
    """Load an ECM arm file and its kinematic file; ``endoscope`` overrides the file's endoscope."""
    path, data = _arm_data(spec)
    roots = _search_roots(path, share)
    if "kinematic" not in data:
        raise ConfigError(f'{path}: missing "kinematic" (not an ECM arm file?)')
    kin_file = _resolve(str(data["kinematic"]), roots, path, "kinematic")
    links = _links(load_jsonc(kin_file), str(kin_file))
    scope = endoscope or data.get("endoscope")
    if not scope:
        raise ConfigError(f'{path}: "endoscope" must be defined (as the dVRK console requires)')
    if scope not in ENDOSCOPE_TILT_RAD:
        raise ConfigError(f'{path}: endoscope type "{scope}" is not supported ({", ".join(ENDOSCOPE_TILT_RAD)})')
    pitch = data.get("mounting_pitch")
    return ECMKinematics(
        name=name,
        generation=str(data.get("generation", "Classic")),
        source=str(path),
        chain=DHChain(links),
        endoscope=str(scope),
        mounting_pitch=None if pitch is None else float(pitch),
        tip_offset=endoscope_tip_offset(str(scope)),
    )


def load_arm(spec: PathLike, tool: str | None = None) -> PSMKinematics | ECMKinematics:
    """Load a PSM or an ECM arm file, deciding by its content (``$id``, ``tool``, ``endoscope``)."""
    path, data = _arm_data(spec)
    schema = str(data.get("$id", ""))
    if "ecm" in schema or "endoscope" in data:
        return load_ecm(path)
    if "psm" in schema or "tool" in data or "tool_detection" in data or tool:
        return load_psm(path, tool=tool)
    if "arms" in data:
        raise ConfigError(f"{path}: this is a setup-joint (SUJ) file; use load_suj or --suj-arm")
    raise ConfigError(f"{path}: cannot tell whether this is a PSM or an ECM arm file")


def load_suj(spec: PathLike) -> SUJKinematics:
    """Load a setup-joint file (Si, Classic or fixed)."""
    path, data = _arm_data(spec)
    src = str(path)
    arms_raw = data.get("arms")
    if not isinstance(arms_raw, list) or not arms_raw:
        raise ConfigError(f'{src}: missing "arms" list (not a setup-joint file?)')
    arms: dict[str, SUJArm] = {}
    generation = "Classic"
    for i, raw in enumerate(arms_raw):
        if not isinstance(raw, Mapping) or "name" not in raw:
            raise ConfigError(f'{src}: arm {i + 1} must be an object with a "name"')
        arm_name = str(raw["name"])
        where = f"{src}, arm {arm_name}"
        if "measured_cp" in raw:
            generation = "Fixed"
            arms[arm_name] = SUJArm(
                name=arm_name,
                chain=DHChain([]),
                world_to_suj=np.eye(4),
                suj_tip_to_base=np.eye(4),
                fixed_cart_T_base=_matrix(raw["measured_cp"], where, "measured_cp"),
            )
            continue
        links = _links(raw, where)
        if any(lk.mode == "passive" for lk in links):
            generation = "Si"
        sim = raw.get("simulated_position")
        sim_arr = None
        n_active = sum(1 for lk in links if lk.mode != "passive")
        if sim is not None:
            sim_arr = np.array(sim, dtype=np.float64)
            if sim_arr.shape != (n_active,):
                raise ConfigError(
                    f'{where}: "simulated_position" has {sim_arr.size} values for {n_active} active joints'
                )
        arms[arm_name] = SUJArm(
            name=arm_name,
            chain=DHChain(links),
            world_to_suj=_frame(raw.get("world_origin_to_SUJ"), where, "world_origin_to_SUJ"),
            suj_tip_to_base=_frame(raw.get("SUJ_tip_to_tool_origin"), where, "SUJ_tip_to_tool_origin"),
            simulated_position=sim_arr,
        )
    return SUJKinematics(source=src, generation=generation, arms=arms)


def console_serials(path: PathLike) -> dict[str, str]:
    """The serial number of each arm of a dVRK console configuration (``console-*.json``).

    dVRK 2.x lists ``"arms": [{"name": "PSM1", "type": "PSM", "serial": "28007"}, ...]``; older files
    name each arm's files after its serial (``"io": "sawRobotIO1394-PSM1-28007.xml"``,
    ``"arm": "PSM1-28007.json"``), which is read where no ``serial`` is given.
    """
    import re

    from dvstear.kinematics.jsonc import load_jsonc

    data = load_jsonc(path)
    arms = data.get("arms")
    if not isinstance(arms, list) or not arms:
        raise ConfigError(f'{path}: no arms (a dVRK console configuration lists them under "arms")')
    out: dict[str, str] = {}
    for arm in arms:
        if not isinstance(arm, dict) or not isinstance(arm.get("name"), str):
            raise ConfigError(f"{path}: each arm needs a name")
        name = arm["name"]
        serial = arm.get("serial")
        if serial is None:
            for key in ("io", "arm", "kinematic"):
                m = re.search(rf"{re.escape(name)}-(\w+?)\.(?:xml|json)$", str(arm.get(key, "")))
                if m:
                    serial = m.group(1)
                    break
        if serial is not None:
            out[name] = str(serial)
    return out
