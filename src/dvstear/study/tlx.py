"""NASA-TLX (Hart and Staveland 1988): six subscales rated 0 to 100, raw and weighted.

* raw TLX: the mean of the six ratings;
* weighted TLX: each subscale's weight is the number of times it was chosen in the 15 pairwise
  comparisons ("which contributed more to the workload of this task?"), 0 to 5, summing to 15;
  the score is ``sum(weight * rating) / 15``.

Pure functions; the study folder stores the answers (:meth:`dvstear.study.folder.Study.record_tlx`).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

from dvstear.errors import DvstearError

__all__ = ["PAIRS", "SUBSCALES", "TlxError", "tlx_scores"]

SUBSCALES = ("mental", "physical", "temporal", "performance", "effort", "frustration")
#: the 15 pairs a participant compares, in the order the form shows them
PAIRS = tuple(itertools.combinations(SUBSCALES, 2))


class TlxError(DvstearError):
    """Answers that are not a complete NASA-TLX."""


def tlx_scores(ratings: Mapping[str, float], choices: Sequence[str] | None = None) -> dict[str, Any]:
    """``{"raw", "weighted" (None without the comparisons), "weights", "ratings"}``.

    ``ratings``: each subscale 0 to 100. ``choices``: for each pair of :data:`PAIRS` in order, the
    subscale the participant chose.
    """
    missing = [s for s in SUBSCALES if s not in ratings]
    extra = sorted(set(ratings) - set(SUBSCALES))
    if missing or extra:
        raise TlxError(f"NASA-TLX ratings: missing {missing}, unknown {extra} (the subscales: {list(SUBSCALES)})")
    r = {s: float(ratings[s]) for s in SUBSCALES}
    bad = {s: v for s, v in r.items() if not 0.0 <= v <= 100.0}
    if bad:
        raise TlxError(f"NASA-TLX ratings are 0 to 100, got {bad}")
    out: dict[str, Any] = {"ratings": r, "raw": sum(r.values()) / 6.0, "weighted": None, "weights": None}
    if choices is None:
        return out
    if len(choices) != len(PAIRS):
        raise TlxError(f"NASA-TLX: {len(PAIRS)} pairwise comparisons, got {len(choices)}")
    weights = dict.fromkeys(SUBSCALES, 0)
    for (a, b), c in zip(PAIRS, choices, strict=True):
        if c not in (a, b):
            raise TlxError(f"NASA-TLX: the pair {a} / {b} was answered {c!r}")
        weights[c] += 1
    out["weights"] = weights
    out["weighted"] = sum(weights[s] * r[s] for s in SUBSCALES) / 15.0
    return out
