"""Repeated wall-clock timing (``time.perf_counter``) and its result :class:`Timing` (seconds).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = [
    "Timing",
    "time_repeats",
]


@dataclass(frozen=True)
class Timing:
    """Wall-clock seconds of repeated calls."""

    times_s: tuple[float, ...]

    @property
    def min_s(self) -> float:
        return min(self.times_s)

    @property
    def median_s(self) -> float:
        return float(statistics.median(self.times_s))

    @property
    def max_s(self) -> float:
        return max(self.times_s)

    def to_dict(self) -> dict[str, Any]:
        """``{"min_s", "median_s", "max_s", "times_s"}``."""
        return {"min_s": self.min_s, "median_s": self.median_s, "max_s": self.max_s,
                "times_s": list(self.times_s)}


def time_repeats(fn: Callable[[], Any], repeats: int, *, warmup: int = 1,
                 budget_s: float | None = None) -> Timing:
    """Time ``fn()`` ``repeats`` times with ``time.perf_counter`` after ``warmup`` calls.

    ``budget_s``: if the (last) warm-up call took ``w`` seconds, at most
    ``max(1, budget_s // w)`` repeats are made (slow methods get fewer repeats;
    the count made is ``len(Timing.times_s)``).
    """
    w = 0.0
    for _ in range(warmup):
        t0 = time.perf_counter()
        fn()
        w = time.perf_counter() - t0
    if budget_s is not None and w > 0:
        repeats = max(1, min(repeats, int(budget_s // w)))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return Timing(tuple(times))
