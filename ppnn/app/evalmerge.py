"""Merge and split per-method :class:`~ppnn.eval.evaluation.Evaluation` objects of one data set.

Evaluations built by ``evaluate_trackset`` on the same track set with the same
seed, bootstrap size, score grid and cut fits share their per-track score, bin
counts and bootstrap weights; only the per-method dictionaries differ (each
method's sums depend on that method's paths alone). Merging them (dictionary
union, after checking that the shared arrays are identical) lets the app
evaluate a method only when it is first shown; selecting methods of one
evaluation (:func:`select_methods`) splits a pass over several methods (one read
of the file, one set of fits and weights) into the per-method entries the app stores.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError

__all__ = ["merge_evaluations", "select_methods"]

_SHARED = ("z_mm", "score", "score_edges", "bin_count", "boot_count")
_PER_METHOD = ("rmse_x", "rmse_y", "bin_sq_sum", "boot_sq_sum")
#: per-method dictionaries that hold only some methods (the predicted sigmas of PPNN+)
_PER_METHOD_SOME = ("sigma_sq_sum", "sigma_sum")


def _some_fields(ev: Any) -> tuple[str, ...]:
    return tuple(name for name in _PER_METHOD_SOME if hasattr(ev, name))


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
    for name in _some_fields(first):  # only the methods that have them (PPNN+'s sigmas)
        merged[name] = {}
        for ev in evs:
            for m, v in getattr(ev, name, {}).items():
                merged[name].setdefault(m, v)
    meta = dict(first.meta)
    meta["methods"] = methods
    meta["estimators"] = {m: e for ev in evs for m, e in (ev.meta.get("estimators") or {}).items()}
    return dataclasses.replace(first, methods=tuple(methods), meta=meta, **merged)


def select_methods(ev: Any, methods: Sequence[str]) -> Any:
    """The evaluation ``ev`` restricted to ``methods`` (in that order; arrays shared, not copied).

    The same numbers as evaluating ``methods`` alone on the same track set with the same
    settings (the per-method sums do not depend on the other methods).

    Raises
    ------
    PPNNError
        If a method was not evaluated in ``ev``.
    """
    methods = tuple(dict.fromkeys(methods))
    absent = [m for m in methods if m not in ev.methods]
    if absent or not methods:
        raise PPNNError(f"select_methods: {absent or 'no method'} not in the evaluation's {list(ev.methods)}")
    if methods == tuple(ev.methods):
        return ev
    per = {name: {m: getattr(ev, name)[m] for m in methods} for name in _PER_METHOD}
    per.update({name: {m: v for m, v in getattr(ev, name).items() if m in methods} for name in _some_fields(ev)})
    meta = dict(ev.meta)
    meta["methods"] = list(methods)
    meta["estimators"] = {m: e for m, e in (ev.meta.get("estimators") or {}).items() if m in methods}
    return dataclasses.replace(ev, methods=methods, meta=meta, **per)
