"""Partial sums of a distributed job: dicts of int64 arrays, added exactly, stored atomically.

A partial is ``{name: int64 array}``: for binning ``sq_fixed`` (G, P) and ``count``
(G,) (:func:`ppnn.distributed.exact.bin_squared_errors`), for simulation ``n_started``,
``n_kept`` (1,), ``nuclear`` (3,) and ``inv_fixed`` (P,).  Two partials of one job
add key by key (:func:`add_partials`, checked int64), so any grouping of chunks gives
the same integers.  On disk a partial is a safetensors file (no pickle) with a JSON
metadata entry naming the job and the chunk; it is written under a temporary name and
renamed (:mod:`ppnn.io.atomic`), so a file that exists is complete.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load_file, save_file

from ppnn.core.errors import PPNNError
from ppnn.distributed.exact import checked_add
from ppnn.io.atomic import atomic_path

__all__ = ["Partial", "empty_bin_partial", "add_partials", "save_partial", "load_partial"]

Partial = dict[str, np.ndarray]


def empty_bin_partial(n_groups: int, n_planes: int) -> Partial:
    """Zero binning partial: ``sq_fixed`` (G, P) and ``count`` (G,) int64."""
    return {"sq_fixed": np.zeros((n_groups, n_planes), np.int64), "count": np.zeros(n_groups, np.int64)}


def add_partials(a: Partial, b: Partial) -> Partial:
    """Key-by-key exact sum of two partials of one job (same keys and shapes)."""
    if a.keys() != b.keys():
        raise PPNNError(f"add_partials: different fields {sorted(a)} and {sorted(b)}")
    return {k: checked_add(a[k], b[k], k) for k in sorted(a)}


def save_partial(path: str | os.PathLike, partial: Partial, meta: dict[str, Any]) -> Path:
    """Write ``partial`` (int64 arrays) and ``meta`` (JSON) to ``path`` atomically."""
    arrays = {k: np.ascontiguousarray(v) for k, v in partial.items()}
    text = json.dumps(meta, sort_keys=True, separators=(",", ":"))
    with atomic_path(path, suffix=".safetensors.tmp") as tmp:
        save_file(arrays, str(tmp), metadata={"ppnn_partial": text})
    return Path(path)


def load_partial(path: str | os.PathLike) -> tuple[Partial, dict[str, Any]]:
    """Read a partial written by :func:`save_partial`: ``(arrays, meta)``.

    Raises
    ------
    PPNNError
        The file is not a readable partial (truncated, another format, no metadata).
    """
    path = Path(path)
    try:
        arrays = load_file(str(path))
        with safe_open(str(path), "np") as fh:
            meta = json.loads((fh.metadata() or {})["ppnn_partial"])
    except (OSError, SafetensorError, ValueError, KeyError, TypeError) as exc:
        raise PPNNError(f"{path}: not a readable partial-sum file ({exc})") from None
    if any(a.dtype != np.int64 for a in arrays.values()):
        raise PPNNError(f"{path}: partial-sum arrays must be int64")
    return arrays, meta
