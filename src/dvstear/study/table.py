"""Per-participant metric tables (CSV): one row per participant, ``participant``, ``group``, then a
column per metric; an empty cell (or ``nan``, ``NA``) is a missing value."""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dvstear.errors import DvstearError

__all__ = ["MetricsTable", "TableError", "read_metrics"]

_MISSING = {"", "nan", "na", "n/a", "none", "null", "-"}


class TableError(DvstearError):
    """A metrics file that is not one row per participant with numeric metrics."""


@dataclass(frozen=True)
class MetricsTable:
    participants: list[str]
    groups: list[str]
    metrics: dict[str, NDArray[np.float64]]
    source: str

    def group_names(self) -> list[str]:
        """The groups in the order they first appear."""
        return list(dict.fromkeys(self.groups))


def read_metrics(path: str | os.PathLike[str]) -> MetricsTable:
    p = Path(path)
    if not p.is_file():
        raise TableError(f"{p}: no such file")
    with p.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise TableError(f"{p}: empty")
    header = [h.strip() for h in rows[0]]
    for need in ("participant", "group"):
        if need not in header:
            raise TableError(f"{p}: no {need!r} column (the header is {header})")
    if len(set(header)) != len(header):
        raise TableError(f"{p}: repeated column names in {header}")
    ip, ig = header.index("participant"), header.index("group")
    names = [h for i, h in enumerate(header) if i not in (ip, ig)]
    if not names:
        raise TableError(f"{p}: no metric columns besides participant and group")
    participants, groups = [], []
    values: dict[str, list[float]] = {n: [] for n in names}
    for k, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise TableError(f"{p}:{k}: {len(row)} cells, the header has {len(header)}")
        pid, grp = row[ip].strip(), row[ig].strip()
        if not pid or not grp:
            raise TableError(f"{p}:{k}: participant and group must not be empty")
        if pid in participants:
            raise TableError(f"{p}:{k}: participant {pid} appears twice (one row per participant)")
        participants.append(pid)
        groups.append(grp)
        for i, h in enumerate(header):
            if i in (ip, ig):
                continue
            cell = row[i].strip()
            if cell.lower() in _MISSING:
                values[h].append(math.nan)
                continue
            try:
                v = float(cell)
            except ValueError:
                raise TableError(f"{p}:{k}: {h} = {cell!r} is not a number (leave it empty if missing)") from None
            if not math.isfinite(v):
                raise TableError(f"{p}:{k}: {h} = {cell!r} is not finite")
            values[h].append(v)
    if not participants:
        raise TableError(f"{p}: a header and no participants")
    return MetricsTable(participants, groups, {k: np.asarray(v) for k, v in values.items()}, str(p))
