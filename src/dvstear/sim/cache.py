"""The twin's on-disk cache: what takes seconds to compute and is the same in every process.

Entries (the planned joint trajectories of a run, the reported joints' offsets along it, the
oracle's API corrections) are named by what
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
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = ["OFFSETS_CACHE_ENTRIES", "ORACLE_CACHE_ENTRIES", "PLAN_CACHE_ENTRIES", "cache_root"]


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


#: planned runs kept on disk (the newest; about 0.1 MB each)
PLAN_CACHE_ENTRIES = 400
#: the reported joints' offsets from the physics along a planned run, kept on disk (the newest;
#: compressed, 0.04-1.6 MB each: the test suite makes about 160, the cache stays under about 300 MB)
OFFSETS_CACHE_ENTRIES = 300


def _prune(folder: Path, pattern: str, keep: int) -> None:
    """The newest ``keep`` entries of a cache folder kept, the others removed."""
    try:
        # entries only: another process's file being written (``.tmp``) is not one to prune
        entries = sorted((e for e in folder.glob(pattern) if ".tmp" not in e.name), key=lambda e: e.stat().st_mtime)
        for old in entries[:-keep]:
            old.unlink(missing_ok=True)
    except OSError as exc:  # a race with another process pruning: nothing else changes
        log.debug("cache %s not pruned: %s", folder, exc)


def _arrays_read(kind: str, key: str) -> dict[str, Array] | None:
    """A cache entry of named float arrays, or None where there is none or it is unreadable (damaged:
    computed again). The caller checks that the arrays are what it asked for."""
    f = _cache_file(kind, key, ".npz")
    if f is None or not f.is_file():
        return None
    try:
        with np.load(f, allow_pickle=False) as z:
            return {n: np.asarray(z[n], dtype=np.float64) for n in z.files}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        log.debug("%s cache entry %s unreadable (%s): computed again", kind, f, exc)
        return None


def _arrays_write(kind: str, key: str, arrays: dict[str, Array], keep: int, compress: bool = False) -> None:
    f = _cache_file(kind, key, ".npz")
    named: dict[str, Any] = dict(arrays)  # (numpy's stubs type savez's keywords as its options)
    save = np.savez_compressed if compress else np.savez
    if f is not None and _cache_put(f, lambda tmp: save(tmp, **named), kind):
        _prune(f.parent, "*.npz", keep)  # the oldest go


def _plan_cache_file(plan_key: str) -> Path | None:
    """Where a twin's planned joint trajectories are kept between processes (seconds of inverse
    kinematics per twin, and every command and test process on the twin plans its own): named by
    :attr:`DVRKTwin._plan_key` and the code it is computed from, like the robot draws."""
    return _cache_file("twin-plans", plan_key, ".npz")


def _grid_read(kind: str, key: str, grid_name: str, grid: Array, widths: dict[str, int]) -> dict[str, Array] | None:
    """The arrays ``name`` -> (len(grid), width) of an entry made on ``grid``, or None where there is
    no entry or it does not fit (damaged, another grid, another shape, not finite: made again)."""
    z = _arrays_read(kind, key)
    if z is None or grid_name not in z or not np.array_equal(z[grid_name], grid) or not set(widths) <= set(z):
        return None
    out = {n: z[n] for n in widths}
    if any(a.shape != (grid.size, widths[n]) or not np.isfinite(a).all() for n, a in out.items()):
        return None
    return out


def _plan_cache_read(plan_key: str, t_nodes: Array, names: tuple[str, ...]) -> dict[str, Array] | None:
    """The joint nodes of each PSM, or None where there is no entry or it does not fit (planned again)."""
    return _grid_read("twin-plans", plan_key, "t_nodes", t_nodes, {n: 6 for n in names})


def _plan_cache_write(plan_key: str, t_nodes: Array, nodes: dict[str, Array]) -> None:
    _arrays_write("twin-plans", plan_key, {"t_nodes": t_nodes, **nodes}, PLAN_CACHE_ENTRIES)


def _offsets_cache_read(key: str, t: Array, widths: dict[str, int]) -> dict[str, Array] | None:
    """The reported-minus-true offsets (``name`` -> (N, width)) on the grid ``t``, or None (computed again)."""
    return _grid_read("twin-offsets", key, "t", t, widths)


def _offsets_cache_write(key: str, t: Array, offsets: dict[str, Array]) -> None:
    _arrays_write("twin-offsets", key, {"t": t, **offsets}, OFFSETS_CACHE_ENTRIES, compress=True)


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
    if f is not None and _cache_put(f, lambda tmp: np.save(tmp, np.asarray(T, dtype=np.float64)), "oracle correction"):
        _prune(f.parent, "*.npy", ORACLE_CACHE_ENTRIES)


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
