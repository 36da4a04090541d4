"""A small graph of named frames.

Edges are rigid transforms ``a_T_b`` between named frames; any two connected frames can be
queried, walking edges forwards or inverted. Redundant paths (cycles) can be checked for
consistency, which catches a transform stored in the wrong direction.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvstear.errors import FrameGraphError
from dvstear.geometry.transforms import check_transform, invert, transform_error

Array = NDArray[np.float64]

__all__ = ["FrameGraph", "Inconsistency"]


@dataclass(frozen=True)
class Inconsistency:
    """An edge that disagrees with another path between the same two frames."""

    parent: str
    child: str
    translation_m: float
    rotation_rad: float


class FrameGraph:
    """Named frames connected by rigid transforms.

    >>> g = FrameGraph()
    >>> g.add("cart", "ecm", cart_T_ecm)   # doctest: +SKIP
    >>> g.get("ecm", "cart")               # inv(cart_T_ecm)  # doctest: +SKIP
    """

    def __init__(self) -> None:
        # _edges[a][b] = a_T_b, stored both ways so a query walks any edge.
        self._edges: dict[str, dict[str, Array]] = {}
        self._given: list[tuple[str, str]] = []

    @property
    def frames(self) -> list[str]:
        return sorted(self._edges)

    def add(self, parent: str, child: str, parent_T_child: ArrayLike) -> None:
        """Add or replace the edge ``parent_T_child`` (maps points in ``child`` into ``parent``)."""
        if parent == child:
            raise FrameGraphError(f"an edge needs two different frames, got '{parent}' twice")
        transform = check_transform(parent_T_child, name=f"{parent}_T_{child}")
        self._edges.setdefault(parent, {})[child] = transform
        self._edges.setdefault(child, {})[parent] = invert(transform)
        if (parent, child) not in self._given and (child, parent) not in self._given:
            self._given.append((parent, child))

    def _path(self, start: str, goal: str) -> list[str]:
        for name in (start, goal):
            if name not in self._edges:
                known = ", ".join(self.frames) or "none"
                raise FrameGraphError(f"unknown frame '{name}' (known frames: {known})")
        previous: dict[str, str | None] = {start: None}
        queue = deque([start])
        while queue:
            node = queue.popleft()
            if node == goal:
                break
            for nxt in self._edges[node]:
                if nxt not in previous:
                    previous[nxt] = node
                    queue.append(nxt)
        if goal not in previous:
            raise FrameGraphError(f"no chain of transforms connects '{start}' and '{goal}'")
        path = [goal]
        while (step := previous[path[-1]]) is not None:
            path.append(step)
        return path[::-1]

    def chain(self, a: str, b: str) -> list[str]:
        """The frames visited from ``a`` to ``b`` (shortest chain)."""
        return self._path(a, b)

    def get(self, a: str, b: str) -> Array:
        """``a_T_b``, composed along the shortest chain (inverting edges as needed)."""
        path = self._path(a, b)
        out = np.eye(4)
        for x, y in pairwise(path):
            out = out @ self._edges[x][y]
        return out

    def check_consistency(self, tol_m: float = 1e-6, tol_rad: float = 1e-6) -> list[Inconsistency]:
        """Edges that disagree with the spanning-tree path between their frames.

        Returns the list of inconsistencies larger than the tolerances (empty when consistent).
        """
        problems: list[Inconsistency] = []
        for parent, child in self._given:
            saved = self._edges[parent].pop(child)
            back = self._edges[child].pop(parent)
            try:
                other = self.get(parent, child)
            except FrameGraphError:
                other = None
            finally:
                self._edges[parent][child] = saved
                self._edges[child][parent] = back
            if other is None:
                continue
            dist, ang = transform_error(saved, other)
            if float(dist) > tol_m or float(ang) > tol_rad:
                problems.append(Inconsistency(parent, child, float(dist), float(ang)))
        return problems
