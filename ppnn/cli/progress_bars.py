"""Progress bars of the Dask commands (``ppnn scan``, ``ppnn radiograph --dask-dir``): one tqdm bar per stage on stderr."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

from ppnn.core.progress import StageProgress

__all__ = ["stage_bars"]


def stage_bars(enabled: bool) -> tuple[StageProgress, Callable[[], None]]:
    """A ``progress(stage, done, total)`` drawing one tqdm bar per stage, and its closer."""
    # tqdm imported here like the rest of the command's libraries (see run())
    from tqdm import tqdm

    bars: dict[str, Any] = {}

    def progress(stage: str, done: int, total: int) -> None:
        if not enabled:
            return
        bar = bars.get(stage)
        if bar is None:
            bar = bars[stage] = tqdm(total=total, desc=stage, unit="chunk", file=sys.stderr, leave=True)
        bar.update(done - bar.n)

    def close() -> None:
        for bar in bars.values():
            bar.close()

    return progress, close
