"""Streaming benchmarks on synthetic tracks: estimators driven chunk by chunk with no
track file (:func:`stream_synthetic`), and synthetic track files for the file pipeline
(:func:`write_synthetic_trackset`)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ppnn import __version__
from ppnn.core.errors import PPNNError
from ppnn.core.progress import Progress
from ppnn.io.trackset import NUCLEAR_NONE, TrackSetMeta, TrackSetWriter
from ppnn.reco.pipeline import StreamStats, high_water_MB, predict_xy, progress_bar
from ppnn.reco.registry import make_estimator
from ppnn.sim.synthetic import synthetic_measurements

__all__ = ["stream_synthetic", "write_synthetic_trackset"]


#: exit energy of 200 MeV protons after 200 mm water: CSDA 86.5 MeV, straggling 1.2 MeV (REFERENCE.md)
EXIT_ENERGY_MeV, EXIT_ENERGY_SPREAD_MeV = 86.5, 1.2


def _synthetic_chunk(rng: np.random.Generator, erng: np.random.Generator, c: int, thickness_mm: float,
                     energy_MeV: float = 200.0) -> dict[str, np.ndarray]:
    """x and y measurements of ``c`` tracks (spreads of :func:`ppnn.sim.synthetic.synthetic_measurements`)
    and their energies (MeV; exit energies from ``erng``), as the fields of :func:`ppnn.reco.pipeline.predict_xy`."""
    s = rng.integers(0, 2**63 - 1, size=2)
    x = synthetic_measurements(c, seed=int(s[0]), thickness_mm=thickness_mm)
    y = synthetic_measurements(c, seed=int(s[1]), thickness_mm=thickness_mm)
    return {"x_in_mm": x["x_in_mm"], "theta_in_rad": x["theta_in_rad"], "x_out_mm": x["x_out_mm"],
            "theta_out_rad": x["theta_out_rad"], "y_in_mm": y["x_in_mm"], "phi_in_rad": y["theta_in_rad"],
            "y_out_mm": y["x_out_mm"], "phi_out_rad": y["theta_out_rad"],
            "energy_in_MeV": np.full(c, energy_MeV, dtype=np.float32),
            "energy_out_MeV": (EXIT_ENERGY_MeV + EXIT_ENERGY_SPREAD_MeV * erng.standard_normal(c)).astype(np.float32)}


def stream_synthetic(n_tracks: int, estimator: Any, *, chunk_size: int = 1_000_000, seed: int = 1,
                     thickness_mm: float = 200.0, sink: Callable[[np.ndarray, np.ndarray], None] | None = None,
                     progress: Progress = True, method: str | None = None,
                     ) -> StreamStats:
    """Stream ``n_tracks`` seeded synthetic tracks through ``estimator`` (x and y) in chunks.

    Each chunk's measurements are generated (seed ``seed``, chunk by chunk: the
    same ``n_tracks``, ``chunk_size`` and seed give the same tracks), predicted by
    :func:`ppnn.reco.pipeline.predict_xy` (energies included, for CSP) into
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
    erng = np.random.default_rng([seed, 1])
    name = method or getattr(estimator, "name", "?")
    update, close = progress_bar(n, f"stream {name}", progress)
    gen_s = predict_s = sink_s = 0.0
    t_start = time.perf_counter()
    try:
        for start in range(0, n, step):
            c = min(step, n - start)
            t0 = time.perf_counter()
            d = _synthetic_chunk(rng, erng, c, thickness_mm)
            t1 = time.perf_counter()
            predict_xy(estimator, d, out_x=bx[:c], out_y=by[:c])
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
                       read_s=gen_s, predict_s=predict_s, write_s=sink_s, peak_rss_MB=high_water_MB())


def write_synthetic_trackset(path: str | os.PathLike, n_tracks: int, *, seed: int = 1,
                             thickness_mm: float = 200.0, energy_MeV: float = 200.0,
                             plane_spacing_mm: float = 1.0, chunk_size: int = 250_000,
                             progress: Progress = True) -> Path:
    """Write a synthetic measurement track set of ``n_tracks`` chunk by chunk (bounded memory).

    Entry/exit measurements as :func:`stream_synthetic`; the interior "true"
    positions are the MLP paths of those measurements (built-in water
    coefficients) - the file exists to time I/O and reconstruction, not physics.
    Energies: ``energy_MeV`` in, 86.5 +- 1.2 MeV out (the 200 MeV CSDA exit energy, REFERENCE.md).
    """
    n = int(n_tracks)
    if n < 1:
        raise PPNNError(f"n_tracks: expected >= 1, got {n_tracks}")
    k = int(round(thickness_mm / plane_spacing_mm))
    z = np.linspace(0.0, thickness_mm, k + 1)
    mlp = make_estimator("mlp-numba", z, energy_MeV=energy_MeV)
    meta = TrackSetMeta(phantom={"name": "water", "slabs": [{"material": "G4_WATER", "thickness_mm": thickness_mm}]},
                        energy_MeV=energy_MeV, physics="synthetic", seed=seed, protons_simulated=n,
                        software_version=__version__, source="synthetic",
                        extra={"generator": "ppnn.bench.streaming.write_synthetic_trackset",
                               "interior": "MLP paths of the synthetic measurements"})
    rng = np.random.default_rng(seed)
    erng = np.random.default_rng([seed, 1])
    update, close = progress_bar(n, "write synthetic", progress)
    try:
        with TrackSetWriter(path, z, meta) as w:
            for start in range(0, n, chunk_size):
                c = min(chunk_size, n - start)
                d = _synthetic_chunk(rng, erng, c, thickness_mm, energy_MeV)
                x, y = predict_xy(mlp, d)
                w.append({"x_mm": x, "y_mm": y, "nuclear": np.full(c, NUCLEAR_NONE, dtype=np.int8),
                          **{k: d[k] for k in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad",
                                               "energy_in_MeV", "energy_out_MeV")}})
                update(c)
    finally:
        close()
    return Path(path)
