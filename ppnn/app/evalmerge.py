"""Merge per-method :class:`~ppnn.eval.evaluation.Evaluation` objects of one data set.

Evaluations built by ``evaluate_trackset`` on the same track set with the same
seed, bootstrap size, score grid and cut fits share their per-track score, bin
counts and bootstrap weights; only the per-method dictionaries differ. Merging
them (dictionary union, after checking that the shared arrays are identical)
lets the app evaluate a method only when it is first shown.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError

__all__ = ["merge_evaluations"]

_SHARED = ("z_mm", "score", "score_edges", "bin_count", "boot_count")
_PER_METHOD = ("rmse_x", "rmse_y", "bin_sq_sum", "boot_sq_sum")


def merge_evaluations(evs: Sequence[Any]) -> Any:
    """One evaluation holding the methods of all of ``evs`` (in order).

    Raises
    ------
    PPNNError
        If the evaluations do not share data set, seed, bootstrap and score arrays.
    """
    if not evs:
        raise PPNNError("merge_evaluations: nothing to merge")
    first = evs[0]
    if len(evs) == 1:
        return first
    for ev in evs[1:]:
        if (ev.dataset, ev.seed, ev.n_boot, ev.ci) != (first.dataset, first.seed, first.n_boot, first.ci):
            raise PPNNError(f"merge_evaluations: {ev.dataset}/{ev.seed}/{ev.n_boot} differs from "
                            f"{first.dataset}/{first.seed}/{first.n_boot}")
        for name in _SHARED:
            if not np.array_equal(getattr(ev, name), getattr(first, name)):
                raise PPNNError(f"merge_evaluations: field {name!r} differs between the evaluations")
    methods: list[str] = []
    merged: dict[str, dict] = {name: {} for name in _PER_METHOD}
    for ev in evs:
        for m in ev.methods:
            if m in methods:
                continue
            methods.append(m)
            for name in _PER_METHOD:
                merged[name][m] = getattr(ev, name)[m]
    meta = dict(first.meta)
    meta["methods"] = methods
    meta["estimators"] = {m: e for ev in evs for m, e in (ev.meta.get("estimators") or {}).items()}
    return dataclasses.replace(first, methods=tuple(methods), meta=meta, **merged)
