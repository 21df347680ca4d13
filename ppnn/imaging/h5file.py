"""HDF5 files of the imaging results (radiographs, CT slices): format tag, JSON ``meta``, datasets with units."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import h5py
import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.core.jsonable import to_jsonable
from ppnn.io.atomic import atomic_path

__all__ = ["write_result_h5", "read_result_h5"]

T = TypeVar("T")


def write_result_h5(path: str | os.PathLike, fmt: str, attrs: Mapping[str, Any], meta: Mapping[str, Any],
                    datasets: Iterable[tuple[str, np.ndarray, str]]) -> Path:
    """Write an HDF5 file atomically (temporary file, then rename); returns its path.

    ``fmt`` goes to the ``format`` attribute, ``attrs`` to further file attributes, ``meta``
    as JSON to ``meta``; each ``(name, array, unit)`` of ``datasets`` becomes a gzip-compressed
    dataset with a ``units`` attribute.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = fmt
            for k, v in attrs.items():
                f.attrs[k] = v
            f.attrs["meta"] = json.dumps(to_jsonable(meta))
            for k, v, unit in datasets:
                d = f.create_dataset(k, data=v, compression="gzip", compression_opts=4)
                d.attrs["units"] = unit
    return path


def read_result_h5(path: str | os.PathLike, fmt: str, what: str, read: Callable[[h5py.File], T]) -> T:
    """``read(file)`` of an HDF5 file whose ``format`` attribute is ``fmt``.

    A missing or unreadable file, another format or a missing entry -> :class:`PPNNError`
    naming the file (``what``: the content, for the message).
    """
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != fmt:
                raise PPNNError(f"{path}: not a {fmt} file")
            return read(f)
    except (OSError, KeyError) as exc:
        raise PPNNError(f"{path}: cannot read the {what}: {exc}") from None
