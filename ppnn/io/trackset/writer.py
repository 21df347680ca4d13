"""Writing track sets to HDF5: the chunked, atomic :class:`TrackSetWriter` and :func:`write_trackset`.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ppnn.core.errors import TrackSetError
from ppnn.io.atomic import PendingFile
from ppnn.io.trackset.memory import TrackSet
from ppnn.io.trackset.meta import TrackSetMeta
from ppnn.io.trackset.schema import OPTIONAL_TRACK_FIELDS, TRACK_FIELDS, UNITS
from ppnn.io.trackset.checks import check_beta, check_z, coerce_fields, coerce_optional

__all__ = [
    "TrackSetWriter",
    "write_trackset",
]


def _chunk_rows(n_planes: int) -> int:
    """Rows per HDF5 chunk of the (N, P) datasets: about 1 MiB of float32, at most 4096."""
    return int(max(64, min(4096, (1 << 20) // (4 * max(1, n_planes)))))


def _pending(path: Path) -> PendingFile:
    try:
        return PendingFile(path)
    except OSError as exc:
        raise TrackSetError(f"{path}: cannot create a file in {path.parent}: {exc}") from None


class TrackSetWriter:
    """Chunked, atomic writer of a track-set file.

    Tracks are appended to a temporary file next to ``path``; :meth:`close`
    writes the metadata and renames it onto ``path`` (an existing file there is
    replaced only then).  As a context manager an exception inside the block
    discards the temporary file and leaves ``path`` untouched.

    Parameters
    ----------
    path : path-like
        Target file (``.h5``).
    z_mm : (P,) array
        Plane depths, mm, strictly increasing from 0.
    meta : TrackSetMeta
        Metadata; may be updated at :meth:`close` (e.g. ``protons_simulated``).
    compression : {"gzip", None}
        HDF5 filter of the datasets (off by default: faster).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        z_mm: Any,
        meta: TrackSetMeta,
        *,
        compression: str | None = None,
    ) -> None:
        if not isinstance(meta, TrackSetMeta):
            raise TrackSetError(f"TrackSetWriter: meta must be a TrackSetMeta, got {type(meta).__name__}")
        if compression not in (None, "gzip"):
            raise TrackSetError(f"TrackSetWriter: compression must be 'gzip' or None, got {compression!r}")
        self.path = Path(path)
        self.z_mm = check_z(z_mm, "TrackSetWriter: ")
        self.meta = meta
        self.n_tracks = 0
        self._beta: np.ndarray | None = None
        self._pending = _pending(self.path)
        self._tmp = self._pending.tmp
        self._closed = False
        self._optional: tuple[str, ...] | None = None  # optional fields, fixed by the first non-empty chunk
        p = self.z_mm.size
        opts: dict[str, Any] = {"compression": compression} if compression else {}
        self._opts = opts
        try:
            self._h5 = h5py.File(self._tmp, "w")
            ds = self._h5.create_dataset("z_mm", data=self.z_mm)
            ds.attrs["units"] = UNITS["z_mm"]
            rows = _chunk_rows(p)
            for name in TRACK_FIELDS:
                if name in ("x_mm", "y_mm"):
                    shape, maxshape, chunks, dtype = (0, p), (None, p), (rows, p), np.float32
                else:
                    shape, maxshape, chunks = (0,), (None,), (65_536,)
                    dtype = np.int8 if name == "nuclear" else np.float32
                d = self._h5.create_dataset(name, shape=shape, maxshape=maxshape, chunks=chunks, dtype=dtype, **opts)
                d.attrs["units"] = UNITS[name]
        except BaseException:
            self.abort()
            raise

    def append(self, chunk: TrackSet | Mapping[str, Any]) -> None:
        """Append tracks: a :class:`TrackSet` or a mapping with the :data:`TRACK_FIELDS` arrays.

        Optional fields (:data:`OPTIONAL_TRACK_FIELDS`) are stored when the first
        non-empty chunk has them; every later chunk must then have the same ones.
        """
        if self._closed:
            raise TrackSetError(f"{self.path}: writer is closed")
        where = f"{self.path}: appended chunk: "
        if isinstance(chunk, TrackSet):
            if chunk.z_mm.shape != self.z_mm.shape or not np.allclose(chunk.z_mm, self.z_mm, rtol=0, atol=1e-9):
                raise TrackSetError(f"{self.path}: appended track set has different z_mm planes")
            fields = {**chunk.fields(), **chunk.optional_fields()}
        else:
            fields = coerce_fields(chunk, self.z_mm.size, where, self.n_tracks)
            m = fields["x_mm"].shape[0]
            for k in OPTIONAL_TRACK_FIELDS:
                if chunk.get(k) is not None:
                    fields[k] = coerce_optional(k, chunk[k], m, where, self.n_tracks)
        n = fields["x_mm"].shape[0]
        if n == 0:
            return
        # a zero-width (N, 0) field (tracker hits of a scanner without planes) holds nothing: not stored
        have = tuple(k for k in OPTIONAL_TRACK_FIELDS if k in fields and 0 not in np.shape(fields[k])[1:])
        if self._optional is None:
            self._optional = have
            for k in have:
                tail = tuple(np.shape(fields[k])[1:])  # () or (K,) for the (N, K) hits
                chunks = (65_536,) if not tail else (_chunk_rows(tail[0]), *tail)
                d = self._h5.create_dataset(k, shape=(0, *tail), maxshape=(None, *tail), chunks=chunks,
                                            dtype=OPTIONAL_TRACK_FIELDS[k][0], **self._opts)
                d.attrs["units"] = UNITS[k]
        elif have != self._optional:
            raise TrackSetError(f"{where}has optional fields {list(have)}, the first chunk had {list(self._optional)}")
        for k in have:
            if tuple(np.shape(fields[k])[1:]) != self._h5[k].shape[1:]:
                raise TrackSetError(f"{where}{k} has shape {np.shape(fields[k])}, the first chunk had (N, {self._h5[k].shape[1]})")
        n0 = self.n_tracks
        for name in (*TRACK_FIELDS, *have):
            d = self._h5[name]
            d.resize(n0 + n, axis=0)
            d[n0 : n0 + n] = fields[name]
        self.n_tracks = n0 + n

    def set_mean_inv_beta2p2(self, values_MeV2: Any) -> None:
        """Set the per-plane mean 1/(beta^2 p^2), MeV^-2, shape (P,)."""
        self._beta = check_beta(values_MeV2, self.z_mm.size, f"{self.path}: ")

    def close(
        self,
        meta_updates: Mapping[str, Any] | None = None,
        *,
        mean_inv_beta2p2_MeV2: Any = None,
    ) -> Path:
        """Write metadata and atomically rename onto ``path``; returns ``path``.

        ``meta_updates`` replaces :class:`TrackSetMeta` fields; its ``extra``
        is merged into the existing one.  A key ``"mean_inv_beta2p2_MeV2"`` in
        it is accepted as the keyword of the same name.
        """
        if self._closed:
            return self.path
        try:
            upd = dict(meta_updates or {})
            if "mean_inv_beta2p2_MeV2" in upd:
                mean_inv_beta2p2_MeV2 = upd.pop("mean_inv_beta2p2_MeV2")
            if mean_inv_beta2p2_MeV2 is not None:
                self.set_mean_inv_beta2p2(mean_inv_beta2p2_MeV2)
            if "extra" in upd:
                upd["extra"] = {**self.meta.extra, **dict(upd["extra"])}
            bad = set(upd) - {f.name for f in dataclasses.fields(TrackSetMeta)}
            if bad:
                raise TrackSetError(f"{self.path}: unknown metadata field(s) {sorted(bad)}")
            self.meta = dataclasses.replace(self.meta, **upd)
            if self._beta is not None:
                ds = self._h5.create_dataset("mean_inv_beta2p2_MeV2", data=self._beta)
                ds.attrs["units"] = UNITS["mean_inv_beta2p2_MeV2"]
            for k, v in self.meta.to_attrs(2 if self._optional else None).items():
                self._h5.attrs[k] = v
            self._h5.close()
            self._pending.commit()
        except BaseException:
            self.abort()
            raise
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Discard the temporary file; ``path`` is left as it was."""
        self._closed = True
        h5 = getattr(self, "_h5", None)
        if h5 is not None:
            try:
                h5.close()
            except Exception:  # noqa: BLE001 - best effort while cleaning up
                pass
        self._pending.discard()

    def __enter__(self) -> TrackSetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        else:
            self.close()


def write_trackset(path: str | os.PathLike, ts: TrackSet, *, compression: str | None = None) -> Path:
    """Write ``ts`` to ``path`` atomically (temporary file, then rename); returns the path."""
    if not isinstance(ts, TrackSet):
        raise TrackSetError(f"write_trackset: expected a TrackSet, got {type(ts).__name__}")
    with TrackSetWriter(path, ts.z_mm, ts.meta, compression=compression) as w:
        w.append(ts)
        if ts.mean_inv_beta2p2_MeV2 is not None:
            w.set_mean_inv_beta2p2(ts.mean_inv_beta2p2_MeV2)
    return Path(path)
