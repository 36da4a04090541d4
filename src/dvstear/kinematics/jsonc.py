"""Reading the dVRK's "JSON with comments" configuration files.

The dVRK console reads JSON with ``//`` and ``/* */`` comments. We parse them with ``pyjson5`` (a
compiled JSON5 parser; JSON5 is a superset of that dialect) rather than stripping comments by hand,
and turn every failure into a :class:`~dvstear.errors.ConfigError` that names the file, the line and
the column. (The pure-Python ``json5`` package took 0.2 s for one setup-joint file, and every
command that builds a cart reads a dozen of them.)
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path
from typing import Any

import pyjson5

from dvstear.errors import ConfigError

__all__ = ["load_jsonc", "loads_jsonc"]


def loads_jsonc(text: str, source: str = "<string>") -> dict[str, Any]:
    """Parse a JSON-with-comments document whose top level is an object."""
    try:
        data = pyjson5.loads(text)
    except pyjson5.Json5Exception as exc:
        raise ConfigError(f"{source}: not valid JSON ({_where(text, exc)})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a JSON object at the top level, got {type(data).__name__}")
    return data


def _line_column(text: str, offset: int) -> str:
    offset = min(max(offset, 0), len(text))
    line = text.count("\n", 0, offset) + 1
    return f"line {line} column {offset - (text.rfind(chr(10), 0, offset) + 1) + 1}"


def _where(text: str, exc: Exception) -> str:
    """pyjson5 says "... near POSITION" (the character's position, counted from 1): say where as a
    line and a column, and where a file that ends early ends."""
    message = str(exc.args[0]) if exc.args else str(exc)
    if isinstance(exc, pyjson5.Json5EOF):
        detail = re.sub(r" ?near (\d+)", lambda m: f" at {_line_column(text, int(m.group(1)) - 1)}", message)
        return f"{_line_column(text, len(text))}: the file ends early ({detail.strip()})"
    m = re.search(r" ?near (\d+)", message)
    if m is None:
        return message
    reason = (message[: m.start()] + message[m.end() :]).strip(" ,")
    return f"{_line_column(text, int(m.group(1)) - 1)}: {reason}"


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
