"""Checks every file reader shares: keys a file may hold (with the nearest valid one for a typo)
and magnitudes that betray the wrong unit."""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["nearest", "unknown_keys"]


def nearest(key: str, allowed: Iterable[str]) -> str | None:
    """The valid key a typo most likely meant (difflib's ratio, 0.6 or better), or None."""
    match = difflib.get_close_matches(str(key), list(allowed), n=1, cutoff=0.6)
    return match[0] if match else None


def unknown_keys(mapping: Mapping[str, Any], allowed: Iterable[str], where: str = "") -> str | None:
    """A readable list of the keys of ``mapping`` not in ``allowed`` (each with its likely meaning),
    or None when every key is known."""
    known = list(allowed)
    bad = [str(k) for k in mapping if str(k) not in known]
    if not bad:
        return None
    parts = []
    for k in bad:
        guess = nearest(k, known)
        parts.append(f'"{k}"' + (f' (did you mean "{guess}"?)' if guess else ""))
    prefix = f"{where}: " if where else ""
    return f"{prefix}unknown key{'s' if len(bad) > 1 else ''} {', '.join(parts)}; valid: {', '.join(known)}"
