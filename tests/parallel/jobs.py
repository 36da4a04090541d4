"""Cheap tasks for the executor's tests, importable by the workers (module-level functions)."""

from __future__ import annotations

import os
import time
from pathlib import Path


def square(x: int, log: str | None = None, sleep_s: float = 0.0) -> int:
    """x squared; each run appends a line to ``log`` (how many times a task ran)."""
    if log:
        with open(log, "a", encoding="utf-8") as f:
            f.write(f"square {x} {os.getpid()}\n")
    time.sleep(sleep_s)
    return x * x


def total(upstream: dict[str, int]) -> int:
    return sum(upstream.values())


def fails(robot: int) -> int:
    raise RuntimeError(f"the twin of robot {robot} fell over")


def wait_for(flag: str, x: int) -> int:
    """Waits until ``flag`` exists (the test says when), then returns x."""
    while not Path(flag).exists():
        time.sleep(0.05)
    return x
