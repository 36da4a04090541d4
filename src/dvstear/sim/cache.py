"""The twin's on-disk cache: what takes seconds to compute and is the same in every process.

Entries (the planned joint trajectories of a run, the oracle's API corrections) are named by what
they are computed from: their key and the code of the packages that compute them (a change of the
code makes new entries). Each is written whole or not at all (a temporary file renamed over it), so
several processes (the test workers, Dask's workers on one machine) may read and write the same
cache at once.
``DVSTEAR_CACHE_DIR`` says where (default ``~/.cache/dvstear``; ``off`` for none).
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = ["ORACLE_CACHE_ENTRIES", "PLAN_CACHE_ENTRIES", "cache_root"]


def cache_root() -> Path | None:
    """``$DVSTEAR_CACHE_DIR`` or ``~/.cache/dvstear``; None with ``DVSTEAR_CACHE_DIR=off``."""
    root = os.environ.get("DVSTEAR_CACHE_DIR") or str(Path.home() / ".cache" / "dvstear")
    return None if root.lower() in ("off", "0", "none") else Path(root)


def _cache_file(kind: str, key: str, suffix: str) -> Path | None:
    """A cache entry's path: named by ``key`` and by the code it is computed from."""
    root = cache_root()
    if root is None:
        return None
    h = hashlib.sha256(key.encode())
    h.update(_code_digest())
    return root / kind / f"{h.hexdigest()[:32]}{suffix}"


def _cache_put(f: Path, write: Callable[[Path], object], what: str) -> bool:
    """Write a cache entry whole or not at all (a temporary file renamed over it: a reader never
    sees half an entry). An unwritable cache (a read-only home) leaves it to be made again."""
    try:
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_name(f"{f.stem}.{os.getpid()}.{threading.get_ident()}.tmp{f.suffix}")
        write(tmp)
        os.replace(tmp, f)
        return True
    except OSError as exc:
        log.debug("%s not cached: %s", what, exc)
        return False


#: planned runs kept on disk (the newest)
PLAN_CACHE_ENTRIES = 400


def _plan_cache_file(plan_key: str) -> Path | None:
    """Where a twin's planned joint trajectories are kept between processes (seconds of inverse
    kinematics per twin, and every command and test process on the twin plans its own): named by
    :attr:`DVRKTwin._plan_key` and the code it is computed from, like the robot draws."""
    return _cache_file("twin-plans", plan_key, ".npz")


def _plan_cache_read(plan_key: str, t_nodes: Array, names: tuple[str, ...]) -> dict[str, Array] | None:
    """The joint nodes of each PSM, or None where there is no entry or it does not fit (damaged,
    another node grid: planned again)."""
    f = _plan_cache_file(plan_key)
    if f is None or not f.is_file():
        return None
    try:
        with np.load(f, allow_pickle=False) as z:
            if not np.array_equal(z["t_nodes"], t_nodes):
                return None
            out = {n: np.asarray(z[n], dtype=np.float64) for n in names}
    except (OSError, ValueError, KeyError, EOFError) as exc:
        log.debug("twin plan cache entry %s unreadable (%s): planned again", f, exc)
        return None
    if any(q.shape != (t_nodes.size, 6) or not np.isfinite(q).all() for q in out.values()):
        return None
    return out


def _plan_cache_write(plan_key: str, t_nodes: Array, nodes: dict[str, Array]) -> None:
    f = _plan_cache_file(plan_key)
    arrays: dict[str, Any] = {"t_nodes": t_nodes, **nodes}
    if f is None or not _cache_put(f, lambda tmp: np.savez(tmp, **arrays), "twin plan"):
        return
    try:
        # entries only: another process's file being written (``.tmp``) is not one to prune
        entries = sorted((e for e in f.parent.glob("*.npz") if ".tmp" not in e.name), key=lambda e: e.stat().st_mtime)
        for old in entries[:-PLAN_CACHE_ENTRIES]:  # about 0.3 MB each: the oldest go
            old.unlink(missing_ok=True)
    except OSError as exc:  # a race with another process pruning: nothing else changes
        log.debug("twin plan cache not pruned: %s", exc)


#: the oracle's API corrections kept on disk (the newest; 200 bytes each)
ORACLE_CACHE_ENTRIES = 2000


def _oracle_cache_file(key: str) -> Path | None:
    """Where the API correction of a perfect touch session is kept between processes
    (:func:`dvstear.sim.oracle.oracle_api_correction`: a touch session's physics, a second or two,
    in every command, test and Dask worker that runs on the oracle's calibration)."""
    return _cache_file("twin-oracle", key, ".npy")


def _oracle_cache_read(key: str) -> Array | None:
    """The (4, 4) correction, or None where there is no entry or it is not one (damaged)."""
    f = _oracle_cache_file(key)
    if f is None or not f.is_file():
        return None
    try:
        T = np.asarray(np.load(f, allow_pickle=False), dtype=np.float64)
    except (OSError, ValueError, EOFError) as exc:
        log.debug("oracle cache entry %s unreadable (%s): computed again", f, exc)
        return None
    return T if T.shape == (4, 4) and np.isfinite(T).all() else None


def _oracle_cache_write(key: str, T: Array) -> None:
    f = _oracle_cache_file(key)
    if f is None or not _cache_put(f, lambda tmp: np.save(tmp, np.asarray(T, dtype=np.float64)), "oracle correction"):
        return
    try:
        entries = sorted((e for e in f.parent.glob("*.npy") if ".tmp" not in e.name), key=lambda e: e.stat().st_mtime)
        for old in entries[:-ORACLE_CACHE_ENTRIES]:
            old.unlink(missing_ok=True)
    except OSError as exc:  # a race with another process pruning
        log.debug("oracle cache not pruned: %s", exc)


#: besides the packages of :func:`_code_digest`, the modules the oracle's correction is computed with
_DIGEST_FILES = ("chain.py", "calibration/api_correction.py")


@functools.lru_cache(maxsize=1)
def _code_digest() -> bytes:
    pkg = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for sub in ("sim", "kinematics", "tasks", "geometry"):
        for f in sorted((pkg / sub).rglob("*")):
            if f.is_file() and f.suffix in (".py", ".yaml", ".json", ".jsonc"):
                h.update(f.relative_to(pkg).as_posix().encode())
                h.update(f.read_bytes())
    for name in _DIGEST_FILES:
        h.update(name.encode())
        h.update((pkg / name).read_bytes())
    return h.digest()
