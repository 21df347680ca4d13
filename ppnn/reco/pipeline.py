"""The one chunked reconstruction pipeline: estimators applied to track sets, in memory or file to file.

* :func:`predict_xy` - one block of tracks: x (with theta) and y (with phi)
  through an estimator, passing what it needs (per-track energies to CSP).
* :func:`iter_track_chunks` - consecutive blocks of a track set, in memory
  (:class:`ppnn.io.trackset.TrackSet` or any object with its fields) or on disk
  (:class:`ppnn.io.trackset.TrackSetReader`); the evaluation reads through it too.
* :func:`reconstruct` - every track of an in-memory track set: (x_pred, y_pred).
* :func:`reconstruct_file` - a track-set file to a paths file (the ``ppnn-paths``
  format of ``python -m ppnn reconstruct``: ``x_pred_mm``, ``y_pred_mm`` (N, P),
  ``z_mm``, ``metadata_json``), chunk by chunk into two reused (chunk, P)
  buffers, written atomically (:mod:`ppnn.io.atomic`).  Memory is
  O(chunk_size x P) whatever N; a tqdm bar on stderr shows tracks/s.

Scanner data (a track set with the ``*_meas`` fields of a non-ideal scanner,
:mod:`ppnn.reco.measured`): an estimator whose ``inputs`` is ``"measured"``
(``mlp-tracker``, ``mlp-energy``, ``csp-opt``, ``slp-meas``, ``mlp-meas``) is fed the
scanner's measurement - :func:`fields_for` reads the measured fields when the set
has them and :func:`predict_xy` maps them (:func:`ppnn.reco.measured.measured_inputs`,
entry energy from :func:`entry_energy_for`) - while the true path stays in
``x_mm``/``y_mm`` for the RMSE.  Every other estimator reads the true face values
(an ideal scanner).

Estimators are built by name by :mod:`ppnn.reco.registry`.  Units: mm, rad, MeV.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from ppnn import __version__
from ppnn.core.errors import PPNNError
from ppnn.core.resources import peak_rss_MB
from ppnn.io.atomic import atomic_path
from ppnn.io.paths_file import create_paths_datasets, create_sigma_datasets
from ppnn.io.trackset import open_trackset
from ppnn.nn.modelio import LoadedModel
from ppnn.reco.base import PathEstimator, estimator_metadata
from ppnn.reco.grid import on_depth_grid
from ppnn.reco.measured import MEASURED_READ_FIELDS, entry_energy_of, has_measurement, measured_inputs
from ppnn.reco.registry import estimator_for_tracks

__all__ = [
    "ANGLE_FIELDS",
    "ENERGY_FIELDS",
    "StreamStats",
    "progress_bar",
    "progress_callback",
    "high_water_MB",
    "fields_for",
    "uses_measurement",
    "entry_energy_for",
    "predict_xy",
    "track_count",
    "iter_track_chunks",
    "plane_columns",
    "reconstruct",
    "reconstruct_file",
]

#: the measured angles every estimator reads
ANGLE_FIELDS: tuple[str, ...] = ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad")
#: the per-track energies (MeV) of estimators with ``accepts_energy`` (CSP: per-track WEPL)
ENERGY_FIELDS: tuple[str, ...] = ("energy_in_MeV", "energy_out_MeV")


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


def high_water_MB() -> float:
    """Peak resident memory of this process so far, MB (VmHWM, else ru_maxrss)."""
    d = peak_rss_MB()
    return float(d.get("VmHWM_MB", d["ru_maxrss_MB"]))


def progress_bar(total: int, desc: str, progress: bool | Callable[[int, int], None]
                 ) -> tuple[Callable[[int], None], Callable[[], None]]:
    """``(update(n_more), close())`` for a tqdm bar on stderr, a ``callback(done, total)`` or nothing."""
    if callable(progress):
        done = [0]

        def update(n: int) -> None:
            done[0] += n
            progress(done[0], total)

        return update, lambda: None
    if progress:
        bar = tqdm(total=total, unit="track", unit_scale=True, file=sys.stderr, desc=desc, smoothing=0.1)
        return bar.update, bar.close
    return (lambda n: None), (lambda: None)


def progress_callback(desc: str, enabled: bool = True
                      ) -> tuple[Callable[[int, int], None], Callable[[], None]]:
    """``(callback(done, total), close())`` drawing a tqdm bar on stderr (nothing when not ``enabled``).

    For callers that report absolute progress (the simulator, the evaluation).
    """
    if not enabled:
        return (lambda done, total: None), (lambda: None)
    bar = tqdm(total=0, desc=desc, unit="track", unit_scale=True, file=sys.stderr, leave=False)

    def callback(done: int, total: int) -> None:
        if bar.total != total:
            bar.total = total
        bar.n = done
        bar.refresh()

    return callback, bar.close


def uses_measurement(estimator: Any, tracks: Any) -> bool:
    """True when ``estimator`` takes measured inputs (``inputs == "measured"``) and ``tracks``
    (a TrackSet, a TrackSetReader or a block of fields) holds a scanner's measurement."""
    return getattr(estimator, "inputs", None) == "measured" and tracks is not None and has_measurement(tracks)


def entry_energy_for(tracks: Any) -> float | None:
    """Estimated entry energy (MeV) of the measured inputs of ``tracks``: the beam energy less
    the mean upstream tracker loss (:func:`ppnn.reco.measured.entry_energy_of`); None for a
    set without a measurement or without metadata."""
    meta = getattr(tracks, "meta", None)
    if meta is None or not has_measurement(tracks):
        return None
    return entry_energy_of(meta)


def fields_for(estimator: Any, tracks: Any = None) -> tuple[str, ...]:
    """The track fields ``estimator`` needs: (N, P) positions (their endpoint columns; the
    truth of the RMSE), the angles, the energies if it takes them (``accepts_energy``), any
    further fields it names in ``track_fields`` (PPNN+: ``energy_out_MeV``) and, for an
    estimator of measured inputs on a set ``tracks`` that has them, the measured fields
    (:data:`ppnn.reco.measured.MEASURED_READ_FIELDS`)."""
    extra = ENERGY_FIELDS if getattr(estimator, "accepts_energy", False) else ()
    extra = (*extra, *getattr(estimator, "track_fields", ()))
    if uses_measurement(estimator, tracks):
        extra = (*extra, *MEASURED_READ_FIELDS)
    return ("x_mm", "y_mm", *ANGLE_FIELDS, *dict.fromkeys(extra))


def predict_xy(estimator: PathEstimator, fields: dict[str, np.ndarray], *,
               out_x: np.ndarray | None = None, out_y: np.ndarray | None = None,
               energy_in_MeV: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``estimator`` to x (with theta) and y (with phi) of one block of tracks.

    Parameters
    ----------
    estimator : PathEstimator
    fields : dict
        (N, P) ``x_mm``/``y_mm`` (only the endpoint columns are read) or (N,)
        ``x_in_mm``/``x_out_mm``/``y_in_mm``/``y_out_mm``; the (N,) angles (rad);
        ``energy_in_MeV``/``energy_out_MeV`` (N,) for estimators that take them
        (``accepts_energy``: CSP's per-track WEPL) - required for those.
    out_x, out_y : (N, P) float32/float64, optional
        Preallocated outputs.
    energy_in_MeV : float, optional
        Estimated entry energy (MeV) of measured inputs (:func:`entry_energy_for`);
        required when the estimator takes measured inputs and the block holds them.

    Returns
    -------
    (x_pred, y_pred) : (N, P) arrays, mm

    An estimator with its own ``predict_xy(fields, out_x=, out_y=)`` (PPNN+, which
    reads both projections and the exit energy at once) is called with the block (its
    measured inputs when it takes them).
    An estimator with ``inputs == "measured"`` is fed the block's measured fields
    when it has them (:func:`ppnn.reco.measured.measured_inputs`: tracker-extrapolated
    positions and angles, measured exit energy, ``energy_in_MeV`` as entry energy).
    """
    if uses_measurement(estimator, fields):
        fields = measured_inputs(fields, energy_in_MeV=energy_in_MeV)
    joint = getattr(estimator, "predict_xy", None)
    if joint is not None:
        return joint(fields, out_x=out_x, out_y=out_y)

    def ends(axis: str) -> tuple[np.ndarray, np.ndarray]:
        if f"{axis}_in_mm" in fields:
            return fields[f"{axis}_in_mm"], fields[f"{axis}_out_mm"]
        a = fields[f"{axis}_mm"]
        return np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, -1])

    kw: dict[str, Any] = {}
    if getattr(estimator, "accepts_energy", False):
        missing = [f for f in ENERGY_FIELDS if f not in fields]
        if missing:
            raise PPNNError(f"{estimator.name}: needs the per-track energies {missing}")
        kw = {k: fields[k] for k in ENERGY_FIELDS}
    xi, xo = ends("x")
    yi, yo = ends("y")
    px = estimator.predict(xi, fields["theta_in_rad"], xo, fields["theta_out_rad"], out=out_x, **kw)
    py = estimator.predict(yi, fields["phi_in_rad"], yo, fields["phi_out_rad"], out=out_y, **kw)
    return px, py


def track_count(tracks: Any) -> int:
    """Number of tracks N of a TrackSet, a TrackSetReader or any object with the (N,) angles."""
    n = getattr(tracks, "n_tracks", None)
    return int(n) if n is not None else int(np.asarray(tracks.theta_in_rad).shape[0])


def iter_track_chunks(tracks: Any, chunk_size: int, fields: Sequence[str], *, reuse: bool = False
                      ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Yield ``(first track index, {field: block})`` over consecutive blocks of ``chunk_size`` tracks.

    ``tracks`` is a :class:`~ppnn.io.trackset.TrackSetReader` (read from disk,
    validated, block by block; ``reuse``: into the same buffers each time, see
    :meth:`~ppnn.io.trackset.TrackSetReader.iter_chunks`) or an in-memory track set
    (views, no copy).
    """
    if int(chunk_size) < 1:
        raise PPNNError(f"chunk_size: expected >= 1, got {chunk_size}")
    if hasattr(tracks, "iter_chunks"):
        start = 0
        kw = {"reuse": True} if reuse else {}  # sources without buffer reuse take the plain call
        for chunk in tracks.iter_chunks(int(chunk_size), list(fields), **kw):
            yield start, chunk
            start += chunk[fields[0]].shape[0]
        return
    n = track_count(tracks)
    arrays = {f: getattr(tracks, f) for f in fields}
    for s in range(0, n, int(chunk_size)):
        yield s, {f: a[s:s + int(chunk_size)] for f, a in arrays.items()}


def plane_columns(tracks: Any, name: str, planes: Sequence[int]) -> np.ndarray:
    """Columns ``planes`` (e.g. ``(0, -1)``: entrance and exit) of ``x_mm`` or ``y_mm``: (N, len(planes)) mm.

    From a :class:`~ppnn.io.trackset.TrackSetReader` only those columns are read
    (:meth:`~ppnn.io.trackset.TrackSetReader.read_plane_columns`); from an
    in-memory track set they are taken from its array.
    """
    if hasattr(tracks, "read_plane_columns"):
        return tracks.read_plane_columns(name, planes)
    return np.asarray(getattr(tracks, name))[:, list(planes)]


def _check_planes(estimator: Any, z_mm: np.ndarray, where: str) -> None:
    ez = np.asarray(estimator.z_mm)
    if ez.shape != np.shape(z_mm) or not np.allclose(ez, z_mm, rtol=0, atol=1e-9):
        raise PPNNError(f"estimator z_mm ({ez.size} planes) differs from {where}'s planes ({np.size(z_mm)})")


def reconstruct(tracks: Any, estimator: PathEstimator) -> tuple[np.ndarray, np.ndarray]:
    """Predicted ``(x_pred, y_pred)``, each (N, P) mm, for every track of an in-memory track set."""
    _check_planes(estimator, np.asarray(tracks.z_mm), "the track set")
    return predict_xy(estimator, {f: getattr(tracks, f) for f in fields_for(estimator, tracks)},
                      energy_in_MeV=entry_energy_for(tracks))


def reconstruct_file(in_path: str | os.PathLike, out_path: str | os.PathLike, method: str = "mlp-numba", *,
                     estimator: PathEstimator | None = None,
                     model: str | os.PathLike | LoadedModel | None = None,
                     mlp_coeffs: str | os.PathLike | None = None, log_factor: bool = True,
                     chunk_size: int = 262_144, dtype: Any = np.float32,
                     progress: bool | Callable[[int, int], None] = True,
                     depth_step_mm: float | None = None) -> StreamStats:
    """Reconstruct every track of ``in_path`` into the paths file ``out_path`` in bounded memory.

    Parameters
    ----------
    in_path : path-like
        Track-set file (``ppnn.io.trackset`` format).
    out_path : path-like
        Paths file to write (``ppnn-paths``: ``x_pred_mm``, ``y_pred_mm`` (N, P) in mm).
    method : str
        A method of :data:`ppnn.reco.registry.ESTIMATORS`, built for the file by
        :func:`ppnn.reco.registry.estimator_for_tracks` (ignored when
        ``estimator`` is given, except as the recorded name).
    estimator : PathEstimator, optional
        A ready estimator (its ``z_mm`` must match the file's planes).
    model : path or LoadedModel, optional
        PPNN model of the ``ppnn*`` methods.
    mlp_coeffs, log_factor
        MLP calibration (see :func:`~ppnn.reco.registry.estimator_for_tracks`).
    chunk_size : int
        Tracks per chunk; memory is about ``chunk_size * P * 4 * 4`` bytes (input
        chunk, two output buffers) plus the reader's chunk.
    dtype : float32 or float64
        Output precision.
    progress : bool or callable(done, total)
        tqdm bar on stderr (default) or a callback.
    depth_step_mm : float, optional
        Predict on the depths ``0, d, 2d, ..., L`` (exit included) instead of the
        file's planes (:func:`ppnn.reco.grid.on_depth_grid`); required for a
        track set without interior truth (a two-plane GATE scan).

    Returns
    -------
    StreamStats
    """
    if int(chunk_size) < 1:
        raise PPNNError(f"chunk_size: expected >= 1, got {chunk_size}")
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise PPNNError(f"dtype: expected float32 or float64, got {dtype}")
    out_path = Path(out_path)
    t_start = time.perf_counter()
    read_s = predict_s = write_s = 0.0
    with open_trackset(in_path) as r:
        grid = on_depth_grid(r, depth_step_mm, where=f"{in_path}: ")  # the file's planes, or a depth grid
        n, p = r.n_tracks, grid.z_mm.size
        note = None
        est = estimator
        if est is None:
            est, note = estimator_for_tracks(method, grid, model=model, mlp_coeffs=mlp_coeffs,
                                             log_factor=log_factor, dtype=dtype)
        _check_planes(est, grid.z_mm, str(in_path))
        step = int(min(chunk_size, max(n, 1)))
        bx = np.empty((step, p), dtype=dtype)
        by = np.empty((step, p), dtype=dtype)
        meta = {"method": method, "estimator": estimator_metadata(est), "mlp_calibration": note,
                "tracks_file": str(in_path), "n_tracks": n, "energy_MeV": r.meta.energy_MeV,
                "phantom": r.meta.phantom, "software_version": __version__,
                "model_dir": str(getattr(model, "path", model)) if model is not None else None,
                "chunk_size": step, "writer": "ppnn.reco.pipeline.reconstruct_file",
                "depth_step_mm": depth_step_mm, "measured_inputs": uses_measurement(est, r),
                "entry_energy_MeV": entry_energy_for(r) if uses_measurement(est, r) else None}
        # estimators that predict their uncertainty (ppnn-plus) also write x_sigma_mm, y_sigma_mm
        sigma = bool(getattr(est, "predicts_sigma", False))
        if sigma:
            meta["sigma"] = "x_sigma_mm, y_sigma_mm (N, P-2): predicted standard deviation at z_mm[1:-1], mm"
            bsx = np.empty((step, p - 2), dtype=dtype)
            bsy = np.empty((step, p - 2), dtype=dtype)
        update, close = progress_bar(n, f"reconstruct {method}", progress)
        try:
            with atomic_path(out_path) as tmp, h5py.File(tmp, "w") as h5:
                dx, dy = create_paths_datasets(h5, grid.z_mm, n, dtype, meta)
                if sigma:
                    dsx, dsy = create_sigma_datasets(h5, n, p, dtype)
                t0 = time.perf_counter()
                e_in = meta["entry_energy_MeV"]  # measured inputs: the estimated entry energy
                for start, chunk in iter_track_chunks(r, step, fields_for(est, r)):
                    t1 = time.perf_counter()
                    read_s += t1 - t0
                    c = chunk["x_mm"].shape[0]
                    if sigma:
                        ins = measured_inputs(chunk, energy_in_MeV=e_in) if uses_measurement(est, chunk) else chunk
                        ox, oy, osx, osy = est.predict_xy_sigma(ins, out_x=bx[:c], out_y=by[:c],
                                                                out_sx=bsx[:c], out_sy=bsy[:c])
                    else:
                        ox, oy = predict_xy(est, chunk, out_x=bx[:c], out_y=by[:c], energy_in_MeV=e_in)
                    t2 = time.perf_counter()
                    predict_s += t2 - t1
                    dx[start:start + c] = ox
                    dy[start:start + c] = oy
                    if sigma:
                        dsx[start:start + c] = osx
                        dsy[start:start + c] = osy
                    t0 = time.perf_counter()
                    write_s += t0 - t2
                    update(c)
        finally:
            close()
    total = time.perf_counter() - t_start
    return StreamStats(method=method, n_tracks=n, chunk_size=step, seconds=total,
                       tracks_per_s=n / total if total > 0 else float("inf"), read_s=read_s,
                       predict_s=predict_s, write_s=write_s, peak_rss_MB=high_water_MB(),
                       out_path=str(out_path))
