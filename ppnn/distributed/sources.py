"""Where a distributed job reads tracks: a track-set file or a chunked track store, cut into tasks.

* :class:`TrackFileSource` - one track-set HDF5 file (``ppnn simulate``, ``import-gate``);
  each task opens it itself and reads its rows (HDF5 readers in separate processes
  run in parallel).  Bootstrap key of a track: its row index.
* :class:`ChunkedTrackStore` - a folder written by the simulate stage
  (:mod:`ppnn.distributed.simulate`): ``store.json`` and one track-set file per chunk
  (``chunk-000000.h5`` ...), each with the primary index of its protons
  (``event_id``), which is the bootstrap key.  Readable by any tool chunk by chunk
  (:meth:`ChunkedTrackStore.iter_chunks`, like :class:`ppnn.io.trackset.TrackSetReader`).
* :func:`open_source` - either, from a path.

A source gives a :class:`SourceHeader` (what an estimator needs: planes, metadata,
mean 1/(beta^2 p^2)), a plan of :class:`ChunkSpec` tasks, an ``identity`` (for resuming:
changes when the input changes) and a ``description`` (for results: the content only,
no paths, chunking or timing, so equal inputs give equal result bytes).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.distributed.exact import MAX_ROWS_PER_TASK
from ppnn.io.trackset import TrackSetMeta, open_trackset, require_interior_truth

__all__ = [
    "STORE_FORMAT",
    "STORE_MANIFEST",
    "SourceHeader",
    "ChunkSpec",
    "TrackFileSource",
    "ChunkedTrackStore",
    "open_source",
    "content_description",
    "canonical_sha256",
    "meta_dict",
]

STORE_FORMAT = "ppnn-track-store"  #: ``format`` entry of a store's manifest
STORE_MANIFEST = "store.json"  #: a store's manifest file name


def canonical_sha256(obj: Any) -> str:
    """SHA-256 of the canonical JSON of ``obj`` (sorted keys, no spaces)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


@dataclass(frozen=True, eq=False)
class SourceHeader:
    """A track set without its tracks: what :func:`ppnn.reco.registry.estimator_for_tracks` reads.

    Attributes
    ----------
    z_mm : (P,) float64
        Plane depths, mm.
    meta : TrackSetMeta
    mean_inv_beta2p2_MeV2 : (P,) float64 or None
        Mean 1/(beta^2 p^2) per plane, MeV^-2 (MLP calibration of non-built-in energies).
    n_tracks : int
    """

    z_mm: np.ndarray
    meta: TrackSetMeta
    mean_inv_beta2p2_MeV2: np.ndarray | None
    n_tracks: int


def content_description(meta: TrackSetMeta, n_tracks: int, z_mm: np.ndarray) -> dict[str, Any]:
    """The content of a track set as a result records it: no path, chunk size or timing."""
    sim = dict(meta.extra.get("simulation", {}))
    sim.pop("chunk_size", None)
    return {"n_tracks": int(n_tracks), "z_mm": [float(z) for z in z_mm], "energy_MeV": meta.energy_MeV,
            "phantom": meta.phantom, "physics": meta.physics, "seed": meta.seed, "source": meta.source,
            "protons_simulated": meta.protons_simulated, "simulation": sim}


@dataclass(frozen=True)
class ChunkSpec:
    """One task's rows: ``path`` rows ``lo:hi``; bootstrap keys from the row index or ``event_id``.

    ``index`` numbers the tasks of a plan (0, 1, ...); ``key0`` is the key of row ``lo``
    for ``keys == "row"``.
    """

    index: int
    path: str
    lo: int
    hi: int
    key0: int
    keys: Literal["row", "event_id"]

    @property
    def n_rows(self) -> int:
        """Rows of the task."""
        return self.hi - self.lo


def _check_rows(rows_per_task: int) -> int:
    if isinstance(rows_per_task, bool) or not isinstance(rows_per_task, (int, np.integer)) \
            or not 1 <= rows_per_task <= MAX_ROWS_PER_TASK:
        raise PPNNError(f"rows per task: expected an int in [1, {MAX_ROWS_PER_TASK}], got {rows_per_task!r}")
    return int(rows_per_task)


class TrackFileSource:
    """One track-set file, read by row ranges inside the tasks.

    Parameters
    ----------
    path : path-like
        A ``ppnn-trackset`` HDF5 file with the true interior path (RMSE needs it).

    Raises
    ------
    TrackSetError
        The file is missing, not a track set, or holds no interior truth.
    """

    kind = "file"

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path).resolve()
        with open_trackset(self.path) as r:
            require_interior_truth(r, "a scan's RMSE per depth")
            self.header = SourceHeader(r.z_mm, r.meta, r.mean_inv_beta2p2_MeV2, r.n_tracks)
        if self.header.n_tracks == 0:
            raise PPNNError(f"{self.path}: the track set holds no tracks")
        st = self.path.stat()
        self.identity = {"kind": self.kind, "path": str(self.path), "size": st.st_size, "mtime_ns": st.st_mtime_ns}
        self.description = content_description(self.header.meta, self.header.n_tracks, self.header.z_mm)

    def plan(self, rows_per_task: int) -> list[ChunkSpec]:
        """Tasks of at most ``rows_per_task`` consecutive rows."""
        step = _check_rows(rows_per_task)
        n = self.header.n_tracks
        return [ChunkSpec(i, str(self.path), lo, min(lo + step, n), lo, "row")
                for i, lo in enumerate(range(0, n, step))]


class ChunkedTrackStore:
    """A folder of per-chunk track-set files and their manifest ``store.json``.

    Parameters
    ----------
    path : path-like
        The store folder.

    Raises
    ------
    PPNNError
        No readable manifest, a chunk file missing, or a count that disagrees.
    """

    kind = "store"

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path).resolve()
        mf = self.path / STORE_MANIFEST
        try:
            text = mf.read_text()
            m = json.loads(text)
        except (OSError, ValueError) as exc:
            raise PPNNError(f"{self.path}: not a complete track store (no readable {STORE_MANIFEST}: {exc})") from None
        if not isinstance(m, dict) or m.get("format") != STORE_FORMAT:
            raise PPNNError(f"{mf}: not a {STORE_FORMAT} manifest")
        try:
            self.chunks: list[dict[str, Any]] = list(m["chunks"])
            meta = TrackSetMeta(**m["meta"])
            z = np.asarray(m["z_mm"], dtype=np.float64)
            beta = None if m.get("mean_inv_beta2p2_MeV2") is None else np.asarray(m["mean_inv_beta2p2_MeV2"])
            n = int(sum(int(c["n_kept"]) for c in self.chunks))
        except (KeyError, TypeError, ValueError) as exc:
            raise PPNNError(f"{mf}: bad store manifest ({exc})") from None
        for c in self.chunks:
            if not (self.path / c["file"]).is_file():
                raise PPNNError(f"{self.path}: chunk file {c['file']} listed in {STORE_MANIFEST} is missing")
        if n == 0:
            raise PPNNError(f"{self.path}: the store holds no tracks")
        self.manifest = m
        self.header = SourceHeader(z, meta, beta, n)
        self.identity = {"kind": self.kind, "path": str(self.path), "manifest_sha256": hashlib.sha256(text.encode()).hexdigest()}
        self.description = content_description(meta, n, z)

    @property
    def n_tracks(self) -> int:
        """Tracks in the store."""
        return self.header.n_tracks

    @property
    def z_mm(self) -> np.ndarray:
        """(P,) plane depths, mm."""
        return self.header.z_mm

    @property
    def meta(self) -> TrackSetMeta:
        """The store's metadata."""
        return self.header.meta

    @property
    def mean_inv_beta2p2_MeV2(self) -> np.ndarray | None:
        """(P,) mean 1/(beta^2 p^2), MeV^-2."""
        return self.header.mean_inv_beta2p2_MeV2

    def plan(self, rows_per_task: int) -> list[ChunkSpec]:
        """Tasks of at most ``rows_per_task`` rows, never across a chunk file."""
        step = _check_rows(rows_per_task)
        out: list[ChunkSpec] = []
        for c in self.chunks:
            for lo in range(0, int(c["n_kept"]), step):
                out.append(ChunkSpec(len(out), str(self.path / c["file"]), lo, min(lo + step, int(c["n_kept"])),
                                     0, "event_id"))
        return out

    def iter_chunks(self, chunk_size: int = 100_000, fields: Sequence[str] | None = None, *,
                    reuse: bool = False) -> Iterator[dict[str, np.ndarray]]:
        """Consecutive blocks of at most ``chunk_size`` tracks, file after file (validated);
        ``reuse`` as :meth:`ppnn.io.trackset.TrackSetReader.iter_chunks` (buffers reused per file)."""
        step = _check_rows(chunk_size)
        for c in self.chunks:
            with open_trackset(self.path / c["file"]) as r:
                yield from r.iter_chunks(step, fields, reuse=reuse)


def open_source(path: str | os.PathLike) -> TrackFileSource | ChunkedTrackStore:
    """A :class:`ChunkedTrackStore` for a folder, a :class:`TrackFileSource` for a file."""
    p = Path(path)
    if p.is_dir():
        return ChunkedTrackStore(p)
    return TrackFileSource(p)


def meta_dict(meta: TrackSetMeta) -> dict[str, Any]:
    """JSON-able fields of a :class:`TrackSetMeta` (``TrackSetMeta(**d)`` rebuilds it)."""
    return asdict(meta)
