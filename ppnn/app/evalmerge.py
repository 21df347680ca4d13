"""Merge and split per-method evaluations: the app's names for :meth:`Evaluation.merge` / ``select``.

The rule (which fields are shared, which per method) is the evaluation's own
(:mod:`ppnn.eval.merge_roles`); these two functions only call it.
"""

from __future__ import annotations

from collections.abc import Sequence

from ppnn.eval.evaluation import Evaluation

__all__ = ["merge_evaluations", "select_methods"]


def merge_evaluations(evs: Sequence[Evaluation]) -> Evaluation:
    """:meth:`ppnn.eval.evaluation.Evaluation.merge` of ``evs`` (raises ``PPNNError`` as it does)."""
    return Evaluation.merge(evs)


def select_methods(ev: Evaluation, methods: Sequence[str]) -> Evaluation:
    """:meth:`ppnn.eval.evaluation.Evaluation.select` of ``ev`` (raises ``PPNNError`` as it does)."""
    return ev.select(methods)
