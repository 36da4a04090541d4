"""Reading the dVRK's "JSON with comments" configuration files.

The dVRK console reads JSON with ``//`` and ``/* */`` comments. We parse them with the ``json5``
package (a superset of that dialect) rather than stripping comments by hand, and turn every
failure into a :class:`~dvstear.errors.ConfigError` that names the file and the reason.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import json5

from dvstear.errors import ConfigError

__all__ = ["load_jsonc", "loads_jsonc"]


def loads_jsonc(text: str, source: str = "<string>") -> dict[str, Any]:
    """Parse a JSON-with-comments document whose top level is an object."""
    try:
        data = json5.loads(text)
    except ValueError as exc:
        # json5 reports "<string>:LINE Unexpected ... at column N"; keep line and column.
        detail = str(exc).replace("<string>:", "line ")
        raise ConfigError(f"{source}: not valid JSON ({detail})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a JSON object at the top level, got {type(data).__name__}")
    return data


@functools.lru_cache(maxsize=128)
def _load_cached(path: str, _mtime_ns: int, _size: int) -> dict[str, Any]:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a UTF-8 text file ({exc.reason})") from exc
    return loads_jsonc(text, source=path)


def load_jsonc(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load a configuration file; raises :class:`ConfigError` naming the file on any problem.

    Parsed files are cached by path, modification time and size, so re-reading is cheap. The
    returned dict must not be modified by the caller.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: file not found") from exc
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror})") from exc
    if not p.is_file():
        raise ConfigError(f"{p}: not a file")
    return _load_cached(str(p.resolve()), st.st_mtime_ns, st.st_size)
