"""Reading track sets from HDF5: the lazy, validating :class:`TrackSetReader`, :func:`open_trackset`, :func:`read_trackset`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ppnn.core.errors import TrackSetError
from ppnn.io.trackset.memory import TrackSet
from ppnn.io.trackset.meta import TrackSetMeta
from ppnn.io.trackset.schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    OPTIONAL_2D_FIELDS,
    OPTIONAL_TRACK_FIELDS,
    TRACK_FIELDS,
    UNITS,
)
from ppnn.io.trackset.checks import check_beta, check_values, check_z, coerce_optional

__all__ = [
    "TrackSetReader",
    "open_trackset",
    "read_trackset",
]

_FLOAT_KINDS = "f"


class TrackSetReader:
    """Lazy reader of a track-set file (use :func:`open_trackset`).

    Opening validates the structure (attributes, datasets, shapes, dtypes,
    units, ``z_mm``); values (finiteness, ranges) are validated per chunk as
    they are read.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        where = f"{self.path}: "
        if not self.path.exists():
            raise TrackSetError(f"{self.path}: no such file")
        try:
            self._h5 = h5py.File(self.path, "r", rdcc_nbytes=16 << 20)
        except OSError as exc:
            raise TrackSetError(
                f"{self.path}: not a readable HDF5 track-set file (not HDF5, or truncated): {exc}"
            ) from None
        try:
            self._validate_structure(where)
        except BaseException:
            self._h5.close()
            raise

    def _validate_structure(self, where: str) -> None:
        h5 = self._h5
        fmt = h5.attrs.get("format")
        fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
        if fmt != FORMAT_NAME:
            raise TrackSetError(f"{where}not a ppnn track-set file (file attribute 'format' is {fmt!r}, expected {FORMAT_NAME!r})")
        version = int(h5.attrs.get("format_version", -1))
        if not 1 <= version <= FORMAT_VERSION:
            raise TrackSetError(f"{where}format_version {version} is not supported (this reader: 1..{FORMAT_VERSION})")
        self.meta = TrackSetMeta.from_attrs(h5.attrs, self.path)
        for name in ("z_mm", *TRACK_FIELDS):
            if name not in h5:
                raise TrackSetError(f"{where}dataset {name!r} is missing")
            if not isinstance(h5[name], h5py.Dataset):
                raise TrackSetError(f"{where}{name!r} is not a dataset")
        names = ["z_mm", *TRACK_FIELDS] + (["mean_inv_beta2p2_MeV2"] if "mean_inv_beta2p2_MeV2" in h5 else [])
        for name in names:
            d = h5[name]
            kind = d.dtype.kind
            if name == "nuclear":
                if kind not in "iu":
                    raise TrackSetError(f"{where}dataset 'nuclear' has dtype {d.dtype}, expected int8")
            elif kind not in _FLOAT_KINDS:
                raise TrackSetError(f"{where}dataset {name!r} has dtype {d.dtype}, expected float32/float64")
            units = d.attrs.get("units")
            units = units.decode() if isinstance(units, bytes) else units
            if units is None:
                raise TrackSetError(f"{where}dataset {name!r} has no 'units' attribute (expected {UNITS[name]!r})")
            if units != UNITS[name]:
                raise TrackSetError(f"{where}dataset {name!r} has units {units!r}, expected {UNITS[name]!r}")
        self.z_mm = check_z(h5["z_mm"][()], where)
        p = self.z_mm.size
        n = h5["x_mm"].shape[0] if h5["x_mm"].ndim >= 1 else -1
        for name in TRACK_FIELDS:
            want = (n, p) if name in ("x_mm", "y_mm") else (n,)
            if h5[name].shape != want:
                what = "(N, P)" if len(want) == 2 else "(N,)"
                raise TrackSetError(
                    f"{where}dataset {name!r} has shape {h5[name].shape}, expected {what} = {want} "
                    f"(z_mm has {p} planes, x_mm has {n} tracks)"
                )
        self.n_tracks = int(n)
        self.n_planes = int(p)
        self.mean_inv_beta2p2_MeV2 = (
            check_beta(h5["mean_inv_beta2p2_MeV2"][()], p, where) if "mean_inv_beta2p2_MeV2" in h5 else None
        )
        optional = []
        for name in OPTIONAL_TRACK_FIELDS:
            if name not in h5:
                continue
            d = h5[name]
            ndim = 2 if name in OPTIONAL_2D_FIELDS else 1
            if not isinstance(d, h5py.Dataset) or d.ndim != ndim or d.shape[0] != n:
                want = f"({n}, K)" if ndim == 2 else f"({n},)"
                raise TrackSetError(f"{where}dataset {name!r} must have shape {want} like the other per-track fields")
            want_kind = "iu" if np.dtype(OPTIONAL_TRACK_FIELDS[name][0]).kind == "i" else "f"
            if d.dtype.kind not in want_kind:
                raise TrackSetError(f"{where}dataset {name!r} has dtype {d.dtype}")
            units = d.attrs.get("units")
            units = units.decode() if isinstance(units, bytes) else units
            if units != UNITS[name]:
                raise TrackSetError(f"{where}dataset {name!r} has units {units!r}, expected {UNITS[name]!r}")
            optional.append(name)
        #: the optional fields present in the file
        self.optional_fields: tuple[str, ...] = tuple(optional)

    # -- reading
    def _read_field(self, name: str, rows: slice | np.ndarray) -> np.ndarray:
        d = self._h5[name]
        a = d[rows] if isinstance(rows, slice) else _take_rows(d, rows)
        if name in OPTIONAL_TRACK_FIELDS:
            return a.astype(OPTIONAL_TRACK_FIELDS[name][0], copy=False)
        return a.astype(np.int8 if name == "nuclear" else np.float32, copy=False)

    def read_fields(self, rows: slice | np.ndarray, fields: Sequence[str] | None = None, *, row0: int = 0) -> dict[str, np.ndarray]:
        """Validated arrays of ``fields`` (default: :data:`TRACK_FIELDS`) for ``rows`` (slice or int index).

        Optional fields present in the file (:attr:`optional_fields`) may be asked for by name.
        """
        names = TRACK_FIELDS if fields is None else tuple(fields)
        out = {}
        for name in names:
            if name in OPTIONAL_TRACK_FIELDS and name in self.optional_fields:
                a = self._read_field(name, rows)
                out[name] = coerce_optional(name, a, a.shape[0], f"{self.path}: ", row0)
                continue
            if name not in TRACK_FIELDS:
                known = ", ".join((*TRACK_FIELDS, *self.optional_fields))
                raise TrackSetError(f"{self.path}: unknown field {name!r} (fields in this file: {known})")
            a = self._read_field(name, rows)
            check_values(name, a, f"{self.path}: ", row0)
            out[name] = a
        return out

    def read_plane_columns(self, name: str, planes: Sequence[int]) -> np.ndarray:
        """Columns ``planes`` of the (N, P) field ``name`` (``x_mm`` or ``y_mm``) for every track:
        (N, len(planes)) float32 mm, validated (finite).

        Reads only those columns (a few MB however many planes the file has): the
        entrance and exit positions without the whole (N, P) array in memory.
        """
        if name not in ("x_mm", "y_mm"):
            raise TrackSetError(f"{self.path}: read_plane_columns: {name!r} is not a per-plane field (x_mm, y_mm)")
        d = self._h5[name]
        p = d.shape[1]
        # one column at a time: h5py reads a plain column faster than a fancy multi-column selection
        a = np.stack([np.asarray(d[:, int(c) % p], dtype=np.float32) for c in planes], axis=1)
        check_values(name, a, f"{self.path}: ")
        return a

    def iter_chunks(self, chunk_size: int = 100_000, fields: Sequence[str] | None = None, *,
                    reuse: bool = False) -> Iterator[dict[str, np.ndarray]]:
        """Yield consecutive blocks of at most ``chunk_size`` tracks as ``{field: array}``.

        ``fields`` selects datasets (default all :data:`TRACK_FIELDS`).  Each
        block is validated (finite, ranges) before it is yielded.  ``reuse``: every
        block is read into the same buffers (one allocation per field), so a block's
        arrays are valid only until the next block is read - for consumers that keep
        nothing of a block (it saves the page faults of a fresh array per block and field).
        """
        if int(chunk_size) < 1:
            raise TrackSetError(f"iter_chunks: chunk_size must be >= 1, got {chunk_size}")
        step = int(chunk_size)
        if not reuse:
            for start in range(0, self.n_tracks, step):
                yield self.read_fields(slice(start, min(start + step, self.n_tracks)), fields, row0=start)
            return
        names = TRACK_FIELDS if fields is None else tuple(fields)
        if any(n not in TRACK_FIELDS for n in names):  # optional fields: their own reading and coercion
            yield from self.iter_chunks(chunk_size, fields)
            return
        bufs = {n: np.empty((min(step, self.n_tracks), *self._h5[n].shape[1:]),
                            dtype=np.int8 if n == "nuclear" else np.float32) for n in names}
        for start in range(0, self.n_tracks, step):
            stop = min(start + step, self.n_tracks)
            out = {}
            for n in names:
                view = bufs[n][:stop - start]
                self._h5[n].read_direct(view, np.s_[start:stop])
                check_values(n, view, f"{self.path}: ", start)
                out[n] = view
            yield out

    def read(self, rows: slice | np.ndarray | Sequence[int] | None = None) -> TrackSet:
        """Read tracks (all, a slice, an int index array or a boolean mask) as a :class:`TrackSet`."""
        sel = _normalise_rows(rows, self.n_tracks, self.path)
        row0 = sel.start if isinstance(sel, slice) else 0
        fields = self.read_fields(sel, (*TRACK_FIELDS, *self.optional_fields), row0=row0)
        return TrackSet(z_mm=self.z_mm, meta=self.meta, mean_inv_beta2p2_MeV2=self.mean_inv_beta2p2_MeV2, **fields)

    def close(self) -> None:
        """Close the file."""
        self._h5.close()

    def __len__(self) -> int:
        return self.n_tracks

    def __enter__(self) -> TrackSetReader:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


def _normalise_rows(rows: Any, n: int, path: Path) -> slice | np.ndarray:
    if rows is None:
        return slice(0, n)
    if isinstance(rows, slice):
        return slice(*rows.indices(n))
    idx = np.asarray(rows)
    if idx.dtype == bool:
        if idx.shape != (n,):
            raise TrackSetError(f"{path}: boolean rows mask has shape {idx.shape}, expected ({n},)")
        return np.flatnonzero(idx)
    if idx.dtype.kind not in "iu" or idx.ndim != 1:
        raise TrackSetError(f"{path}: rows must be None, a slice, a 1-D int index or a boolean mask")
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < -n or idx.max() >= n):
        raise TrackSetError(f"{path}: row index out of range for {n} tracks")
    return np.where(idx < 0, idx + n, idx)


def _take_rows(d: h5py.Dataset, idx: np.ndarray, block: int = 65_536) -> np.ndarray:
    """Rows ``idx`` (any order, repeats allowed) of a dataset, reading block by block."""
    out = np.empty((idx.size, *d.shape[1:]), dtype=d.dtype)
    if idx.size == 0:
        return out
    order = np.argsort(idx, kind="stable")
    sidx = idx[order]
    starts = np.arange(sidx[0] - sidx[0] % block, sidx[-1] + 1, block)
    bounds = np.searchsorted(sidx, np.append(starts, sidx[-1] + 1))
    for b0, lo, hi in zip(starts, bounds[:-1], bounds[1:]):  # loop over blocks, not tracks
        if hi > lo:
            local = sidx[lo:hi] - b0
            span = int(local[-1]) + 1
            if hi - lo <= 256 and (hi - lo) * 32 < span:
                # a few scattered rows (example tracks): read just their chunks, not the whole slab
                uniq, inv = np.unique(local, return_inverse=True)
                out[order[lo:hi]] = d[b0 + uniq][inv]
            else:
                out[order[lo:hi]] = d[b0 : b0 + span][local]
    return out


def open_trackset(path: str | os.PathLike) -> TrackSetReader:
    """Open a track-set file lazily (context manager); structure validated now, values per chunk."""
    return TrackSetReader(path)


def read_trackset(path: str | os.PathLike, rows: slice | np.ndarray | Sequence[int] | None = None) -> TrackSet:
    """Read and validate a track-set file (all tracks, or ``rows``: slice, int index or bool mask)."""
    with open_trackset(path) as r:
        return r.read(rows)
