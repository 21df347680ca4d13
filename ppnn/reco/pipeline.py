"""Reconstruct track sets of any size in bounded memory, chunk by chunk.

:func:`reconstruct_file` reads a track-set file (``ppnn.io.trackset``) in chunks,
predicts x (with theta) and y (with phi) for every chunk into two reused
(chunk, P) buffers and writes them to a paths file (the ``ppnn-paths`` format
of ``python -m ppnn reconstruct``: ``x_pred_mm``, ``y_pred_mm`` (N, P), ``z_mm``,
``metadata_json``), atomically (temporary file, then ``os.replace``).  Memory
is O(chunk_size x P) whatever N.  A tqdm bar on stderr shows tracks/s.

:func:`stream_synthetic` pushes N synthetic tracks (seeded generator, chunk by
chunk) through an estimator into reused buffers: the estimator's throughput on
10^8 tracks without 80 GB of files.  :func:`write_synthetic_trackset` makes a
large measurement file chunk by chunk for the file-to-file runs.

Units: mm, rad, MeV.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.core.resources import peak_rss_MB
from ppnn.io.paths import create_paths_datasets

__all__ = [
    "StreamStats",
    "STREAM_METHODS",
    "make_stream_estimator",
    "reconstruct_file",
]

#: methods :func:`make_stream_estimator` builds (owner estimators + fastpath kernels)
STREAM_METHODS: tuple[str, ...] = ("slp", "csp", "mlp", "mlp-reference", "ppnn", "mlp-numba", "ppnn-pwl")


@dataclass(frozen=True)
class StreamStats:
    """Figures of one streaming run (seconds are wall clock)."""

    method: str
    n_tracks: int
    chunk_size: int
    seconds: float
    tracks_per_s: float
    read_s: float        # reading input chunks (file) or generating them (synthetic)
    predict_s: float     # estimator calls (x and y)
    write_s: float       # writing output chunks (0 for a discarding sink)
    peak_rss_MB: float   # VmHWM of this process at the end
    out_path: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict."""
        return asdict(self)


def _peak_rss_MB() -> float:
    d = peak_rss_MB()
    return float(d.get("VmHWM_MB", d["ru_maxrss_MB"]))


def make_stream_estimator(method: str, z_mm: np.ndarray, *, energy_MeV: float,
                          model_dir: str | None = None, mlp_coefficients: Any = None) -> Any:
    """An estimator for ``method`` (owner's via ``make_estimator``, or a fast kernel)."""
    z = np.asarray(z_mm, dtype=np.float64)
    if method not in STREAM_METHODS:
        raise PPNNError(f"method: expected one of {', '.join(STREAM_METHODS)}, got {method!r}")
    if method == "mlp-numba":
        from ppnn.reco.mlp_coefficients import builtin_coefficients
        from ppnn.reco.mlp_numba import FastMLPEstimator

        return FastMLPEstimator(z, mlp_coefficients or builtin_coefficients(energy_MeV))
    if method in ("ppnn", "ppnn-pwl"):
        if model_dir is None:
            raise PPNNError(f"method {method}: a model directory is required")
        from ppnn.nn.modelio import load_model

        model = load_model(Path(model_dir), expect_z_mm=z)
        if method == "ppnn":
            from ppnn.reco.ppnn_estimator import PPNNEstimator

            return PPNNEstimator(model)
        from ppnn.nn.pwl import PiecewiseLinearPPNN

        return PiecewiseLinearPPNN(model.net, model.features, z)
    from ppnn.reco.registry import make_estimator

    return make_estimator(method, z, energy_MeV=energy_MeV, mlp_coefficients=mlp_coefficients)


def _bar(total: int, desc: str, progress: bool | Callable[[int, int], None]):
    """(update(n), close()) for a tqdm bar, a callback(done, total) or nothing."""
    if callable(progress):
        done = [0]

        def update(n: int) -> None:
            done[0] += n
            progress(done[0], total)

        return update, lambda: None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="track", unit_scale=True, file=sys.stderr, desc=desc, smoothing=0.1)
        return bar.update, bar.close
    return (lambda n: None), (lambda: None)


def reconstruct_file(in_path: str | os.PathLike, out_path: str | os.PathLike, method: str = "mlp-numba", *,
                     estimator: Any = None, model_dir: str | None = None, chunk_size: int = 262_144,
                     dtype: Any = np.float32, progress: bool | Callable[[int, int], None] = True,
                     ) -> StreamStats:
    """Reconstruct every track of ``in_path`` into the paths file ``out_path`` in bounded memory.

    Parameters
    ----------
    in_path : path-like
        Track-set file (``ppnn.io.trackset`` format).
    out_path : path-like
        Paths file to write (``ppnn-paths``: ``x_pred_mm``, ``y_pred_mm`` (N, P) in mm).
    method : str
        One of :data:`STREAM_METHODS` (ignored when ``estimator`` is given, except
        as the recorded name).
    estimator : PathEstimator, optional
        A ready estimator (its ``z_mm`` must match the file's planes).
    model_dir : str, optional
        PPNN model for ``ppnn`` / ``ppnn-pwl``.
    chunk_size : int
        Tracks per chunk; memory is about ``chunk_size * P * 4 * 4`` bytes (input
        chunk, two output buffers) plus the reader's chunk.
    dtype : float32 or float64
        Output precision.
    progress : bool or callable(done, total)
        tqdm bar on stderr (default) or a callback.

    Returns
    -------
    StreamStats
    """
    import h5py

    from ppnn import __version__
    from ppnn.io.trackset import open_trackset

    if int(chunk_size) < 1:
        raise PPNNError(f"chunk_size: expected >= 1, got {chunk_size}")
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise PPNNError(f"dtype: expected float32 or float64, got {dtype}")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.name}.tmp{os.getpid()}")
    t_start = time.perf_counter()
    read_s = predict_s = write_s = 0.0
    with open_trackset(in_path) as r:
        n, p = r.n_tracks, r.n_planes
        est = estimator if estimator is not None else make_stream_estimator(
            method, r.z_mm, energy_MeV=r.meta.energy_MeV, model_dir=model_dir)
        if not np.allclose(np.asarray(est.z_mm), r.z_mm, rtol=0, atol=1e-9):
            raise PPNNError(f"estimator z_mm ({len(est.z_mm)} planes) differs from {in_path}'s planes ({p})")
        step = int(min(chunk_size, max(n, 1)))
        bx = np.empty((step, p), dtype=dtype)
        by = np.empty((step, p), dtype=dtype)
        meta = {"method": method, "estimator": _safe_meta(est), "tracks_file": str(in_path), "n_tracks": n,
                "energy_MeV": r.meta.energy_MeV, "phantom": r.meta.phantom, "software_version": __version__,
                "model_dir": model_dir, "chunk_size": step, "writer": "ppnn.reco.pipeline.reconstruct_file"}
        update, close = _bar(n, f"reconstruct {method}", progress)
        fields = ["x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad"]
        try:
            with h5py.File(tmp, "w") as h5:
                dx, dy = create_paths_datasets(h5, r.z_mm, n, dtype, meta)
                start = 0
                t0 = time.perf_counter()
                for chunk in r.iter_chunks(step, fields):
                    t1 = time.perf_counter()
                    read_s += t1 - t0
                    c = chunk["x_mm"].shape[0]
                    xa, ya = chunk["x_mm"], chunk["y_mm"]
                    ox, oy = bx[:c], by[:c]
                    est.predict(np.ascontiguousarray(xa[:, 0]), chunk["theta_in_rad"],
                                np.ascontiguousarray(xa[:, -1]), chunk["theta_out_rad"], out=ox)
                    est.predict(np.ascontiguousarray(ya[:, 0]), chunk["phi_in_rad"],
                                np.ascontiguousarray(ya[:, -1]), chunk["phi_out_rad"], out=oy)
                    t2 = time.perf_counter()
                    predict_s += t2 - t1
                    dx[start:start + c] = ox
                    dy[start:start + c] = oy
                    start += c
                    t0 = time.perf_counter()
                    write_s += t0 - t2
                    update(c)
            os.replace(tmp, out_path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        finally:
            close()
    total = time.perf_counter() - t_start
    return StreamStats(method=method, n_tracks=n, chunk_size=step, seconds=total,
                       tracks_per_s=n / total if total > 0 else float("inf"), read_s=read_s,
                       predict_s=predict_s, write_s=write_s, peak_rss_MB=_peak_rss_MB(),
                       out_path=str(out_path))


def _safe_meta(est: Any) -> Any:
    from ppnn.core.jsonable import to_jsonable

    try:
        return to_jsonable(est.metadata())
    except Exception:  # noqa: BLE001 - metadata is informative only
        return {"method": getattr(est, "name", "?")}
