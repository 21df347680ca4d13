"""Reconstruct track sets of any size in bounded memory, chunk by chunk.

:func:`reconstruct_file` reads a track-set file (``ppnn.trackset``) in chunks,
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

from ppnn.errors import PPNNError
from ppnn.paths_io import create_paths_datasets

__all__ = [
    "StreamStats",
    "STREAM_METHODS",
    "make_stream_estimator",
    "reconstruct_file",
    "stream_synthetic",
    "write_synthetic_trackset",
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
    from ppnn.bench import peak_rss_MB

    d = peak_rss_MB()
    return float(d.get("VmHWM_MB", d["ru_maxrss_MB"]))


def make_stream_estimator(method: str, z_mm: np.ndarray, *, energy_MeV: float,
                          model_dir: str | None = None, mlp_coefficients: Any = None) -> Any:
    """An estimator for ``method`` (owner's via ``make_estimator``, or a ``ppnn.fastpath`` kernel)."""
    z = np.asarray(z_mm, dtype=np.float64)
    if method not in STREAM_METHODS:
        raise PPNNError(f"method: expected one of {', '.join(STREAM_METHODS)}, got {method!r}")
    if method == "mlp-numba":
        from ppnn.estimators.mlp_coefficients import builtin_coefficients
        from ppnn.fastpath import FastMLPEstimator

        return FastMLPEstimator(z, mlp_coefficients or builtin_coefficients(energy_MeV))
    if method in ("ppnn", "ppnn-pwl"):
        if model_dir is None:
            raise PPNNError(f"method {method}: a model directory is required")
        from ppnn.modelio import load_model

        model = load_model(Path(model_dir), expect_z_mm=z)
        if method == "ppnn":
            from ppnn.estimators.ppnn_estimator import PPNNEstimator

            return PPNNEstimator(model)
        from ppnn.fastpath import PiecewiseLinearPPNN

        return PiecewiseLinearPPNN(model.net, model.features, z)
    from ppnn.estimators import make_estimator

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
        Track-set file (``ppnn.trackset`` format).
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
    from ppnn.trackset import open_trackset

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
                "model_dir": model_dir, "chunk_size": step, "writer": "ppnn.streaming.reconstruct_file"}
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
    from ppnn.jsonable import to_jsonable

    try:
        return to_jsonable(est.metadata())
    except Exception:  # noqa: BLE001 - metadata is informative only
        return {"method": getattr(est, "name", "?")}


def _synthetic_chunk(rng: np.random.Generator, c: int, thickness_mm: float) -> dict[str, np.ndarray]:
    """x and y measurements of ``c`` tracks (spreads of :func:`ppnn.bench.synthetic_measurements`)."""
    from ppnn.bench import synthetic_measurements

    s = rng.integers(0, 2**63 - 1, size=2)
    x = synthetic_measurements(c, seed=int(s[0]), thickness_mm=thickness_mm)
    y = synthetic_measurements(c, seed=int(s[1]), thickness_mm=thickness_mm)
    return {"x_in_mm": x["x_in_mm"], "theta_in_rad": x["theta_in_rad"], "x_out_mm": x["x_out_mm"],
            "theta_out_rad": x["theta_out_rad"], "y_in_mm": y["x_in_mm"], "phi_in_rad": y["theta_in_rad"],
            "y_out_mm": y["x_out_mm"], "phi_out_rad": y["theta_out_rad"]}


def stream_synthetic(n_tracks: int, estimator: Any, *, chunk_size: int = 1_000_000, seed: int = 1,
                     thickness_mm: float = 200.0, sink: Callable[[np.ndarray, np.ndarray], None] | None = None,
                     progress: bool | Callable[[int, int], None] = True, method: str | None = None,
                     ) -> StreamStats:
    """Stream ``n_tracks`` seeded synthetic tracks through ``estimator`` (x and y) in chunks.

    Each chunk's measurements are generated (seed ``seed``, chunk by chunk: the
    same ``n_tracks``, ``chunk_size`` and seed give the same tracks), predicted into
    two reused (chunk, P) float32 buffers and handed to ``sink(x_pred, y_pred)``
    (default: discarded, like writing to /dev/null).  Generation time is reported
    separately (``read_s``) from the estimator's (``predict_s``).
    """
    n = int(n_tracks)
    if n < 1 or int(chunk_size) < 1:
        raise PPNNError(f"n_tracks and chunk_size: expected >= 1, got {n_tracks}, {chunk_size}")
    p = len(estimator.z_mm)
    step = int(min(chunk_size, n))
    bx = np.empty((step, p), dtype=np.float32)
    by = np.empty((step, p), dtype=np.float32)
    bx[...] = 0
    by[...] = 0
    rng = np.random.default_rng(seed)
    name = method or getattr(estimator, "name", "?")
    update, close = _bar(n, f"stream {name}", progress)
    gen_s = predict_s = sink_s = 0.0
    t_start = time.perf_counter()
    try:
        for start in range(0, n, step):
            c = min(step, n - start)
            t0 = time.perf_counter()
            d = _synthetic_chunk(rng, c, thickness_mm)
            t1 = time.perf_counter()
            estimator.predict(d["x_in_mm"], d["theta_in_rad"], d["x_out_mm"], d["theta_out_rad"], out=bx[:c])
            estimator.predict(d["y_in_mm"], d["phi_in_rad"], d["y_out_mm"], d["phi_out_rad"], out=by[:c])
            t2 = time.perf_counter()
            if sink is not None:
                sink(bx[:c], by[:c])
            t3 = time.perf_counter()
            gen_s += t1 - t0
            predict_s += t2 - t1
            sink_s += t3 - t2
            update(c)
    finally:
        close()
    total = time.perf_counter() - t_start
    return StreamStats(method=name, n_tracks=n, chunk_size=step, seconds=total, tracks_per_s=n / total,
                       read_s=gen_s, predict_s=predict_s, write_s=sink_s, peak_rss_MB=_peak_rss_MB())


def write_synthetic_trackset(path: str | os.PathLike, n_tracks: int, *, seed: int = 1,
                             thickness_mm: float = 200.0, energy_MeV: float = 200.0,
                             plane_spacing_mm: float = 1.0, chunk_size: int = 250_000,
                             progress: bool | Callable[[int, int], None] = True) -> Path:
    """Write a synthetic measurement track set of ``n_tracks`` chunk by chunk (bounded memory).

    Entry/exit measurements as :func:`stream_synthetic`; the interior "true"
    positions are the MLP paths of those measurements (built-in water
    coefficients) - the file exists to time I/O and reconstruction, not physics.
    Energies: 200 MeV in, 86.5 +- 1.2 MeV out (CSDA exit energy, REFERENCE.md).
    """
    from ppnn import __version__
    from ppnn.estimators.mlp_coefficients import builtin_coefficients
    from ppnn.fastpath import FastMLPEstimator
    from ppnn.trackset import NUCLEAR_NONE, TrackSetMeta, TrackSetWriter

    n = int(n_tracks)
    if n < 1:
        raise PPNNError(f"n_tracks: expected >= 1, got {n_tracks}")
    k = int(round(thickness_mm / plane_spacing_mm))
    z = np.linspace(0.0, thickness_mm, k + 1)
    mlp = FastMLPEstimator(z, builtin_coefficients(energy_MeV))
    meta = TrackSetMeta(phantom={"name": "water", "slabs": [{"material": "G4_WATER", "thickness_mm": thickness_mm}]},
                        energy_MeV=energy_MeV, physics="synthetic", seed=seed, protons_simulated=n,
                        software_version=__version__, source="synthetic",
                        extra={"generator": "ppnn.streaming.write_synthetic_trackset",
                               "interior": "MLP paths of the synthetic measurements"})
    rng = np.random.default_rng(seed)
    erng = np.random.default_rng([seed, 1])
    update, close = _bar(n, "write synthetic", progress)
    try:
        with TrackSetWriter(path, z, meta) as w:
            for start in range(0, n, chunk_size):
                c = min(chunk_size, n - start)
                d = _synthetic_chunk(rng, c, thickness_mm)
                x = mlp.predict(d["x_in_mm"], d["theta_in_rad"], d["x_out_mm"], d["theta_out_rad"])
                y = mlp.predict(d["y_in_mm"], d["phi_in_rad"], d["y_out_mm"], d["phi_out_rad"])
                w.append({"x_mm": x, "y_mm": y, "theta_in_rad": d["theta_in_rad"],
                          "theta_out_rad": d["theta_out_rad"], "phi_in_rad": d["phi_in_rad"],
                          "phi_out_rad": d["phi_out_rad"],
                          "energy_in_MeV": np.full(c, energy_MeV, dtype=np.float32),
                          "energy_out_MeV": (86.5 + 1.2 * erng.standard_normal(c)).astype(np.float32),
                          "nuclear": np.full(c, NUCLEAR_NONE, dtype=np.int8)})
                update(c)
    finally:
        close()
    return Path(path)
