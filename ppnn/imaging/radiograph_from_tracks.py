"""A radiograph of an existing track set (an imported GATE scan, a scanner simulation) along
one estimator's paths.

Where :func:`ppnn.imaging.radiograph.make_radiograph` simulates its own voxel phantom,
this bins the protons of a track-set file: each proton's WEPL (from its entry and exit
energies, :func:`ppnn.imaging.wepl.wepl_mm`) goes to the pixel where the estimated
path crosses ``depth_mm`` (Collins-Fekete et al. 2016, PMB 61 8232), with per-pixel
robust cuts on WEPL and the exit-angle changes (:func:`ppnn.imaging.binning.robust_bin_mean`).
A two-plane scan (no interior truth) is reconstructed on a depth grid (``depth_step_mm``,
:func:`ppnn.reco.grid.on_depth_grid`). A track set carries no phantom map, so
``wepl_true_mm`` is NaN (the meta says so). Units: mm, MeV, rad.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numpy as np

from ppnn import __version__
from ppnn.core.errors import PPNNError
from ppnn.core.jsonable import to_jsonable
from ppnn.imaging.binning import robust_bin_mean
from ppnn.imaging.radiograph import RADIOGRAPH_FORMAT, Radiograph
from ppnn.imaging.wepl import wepl_mm
from ppnn.io.trackset import open_trackset
from ppnn.reco.base import estimator_metadata
from ppnn.reco.grid import on_depth_grid
from ppnn.reco.pipeline import fields_for, predict_xy, progress_bar
from ppnn.reco.registry import estimator_for_tracks

__all__ = ["radiograph_from_tracks"]


def radiograph_from_tracks(tracks_path: str | os.PathLike, *, method: str, depth_mm: float,
                           pixel_mm: float = 1.0, field_x_mm: tuple[float, float] | None = None,
                           field_y_mm: tuple[float, float] | None = None, n_sigma: float = 3.0,
                           model: str | os.PathLike | None = None, mlp_coeffs: str | os.PathLike | None = None,
                           depth_step_mm: float | None = None, run: int | None = None, chunk_size: int = 200_000,
                           progress: bool | Callable[[int, int], None] = False) -> Radiograph:
    """Bin the protons of a track set at ``depth_mm`` along the paths of ``method``.

    Parameters
    ----------
    tracks_path : a ppnn track-set file (e.g. from ``ppnn import-gate``).
    method : a registered estimator (``slp``, ``csp``, ``mlp``, ``ppnn``, ...).
    depth_mm : float, depth of the binning plane from the entrance plane, mm; a plane of
        the reconstruction grid (the file's planes, or ``0, depth_step_mm, ...``).
    pixel_mm : float > 0, pixel size, mm.
    field_x_mm, field_y_mm : (lo, hi) image extent, mm; default the range of the exit positions.
    n_sigma : float >= 0, per-pixel robust cut width (0: plain mean).
    model, mlp_coeffs : as ``ppnn reconstruct``.
    depth_step_mm : reconstruction grid step, mm (required for a two-plane scan).
    run : int, optional; only the protons of this run (``run_id``: one projection of a scan).

    Returns
    -------
    Radiograph with ``wepl_mm`` (ny, nx), ``wepl_true_mm`` NaN, counts and a 1-D profile
    along x (1 pixel wide bins over the central row band).
    """
    if not pixel_mm > 0:
        raise PPNNError(f"pixel_mm: expected > 0, got {pixel_mm}")
    if chunk_size < 1:
        raise PPNNError(f"chunk_size: expected >= 1, got {chunk_size}")
    t0 = time.perf_counter()
    with open_trackset(tracks_path) as reader:
        grid = on_depth_grid(reader, depth_step_mm, where=str(tracks_path))
        est, note = estimator_for_tracks(method, grid, model=model, mlp_coeffs=mlp_coeffs)
        z = np.asarray(est.z_mm, dtype=np.float64)
        col = int(np.argmin(np.abs(z - depth_mm)))
        if abs(z[col] - depth_mm) > 1e-6:
            raise PPNNError(f"--depth-mm {depth_mm:g}: not a reconstruction depth (nearest {z[col]:g} mm; "
                            "choose --depth-step-mm so that it is on the grid)")
        names = tuple(dict.fromkeys((*fields_for(est, reader), "energy_in_MeV", "energy_out_MeV")))
        if run is not None:
            if "run_id" not in reader.optional_fields:
                raise PPNNError(f"--run {run}: {tracks_path} has no run_id per track (not an imported scan)")
            names = (*names, "run_id")
        update, close = progress_bar(reader.n_tracks, "radiograph", progress)
        px, py, w, dth, dph = [], [], [], [], []
        try:
            for chunk in reader.iter_chunks(chunk_size, fields=names):
                update(len(chunk["energy_out_MeV"]))
                if run is not None:
                    keep = chunk.pop("run_id") == run
                    chunk = {k: v[keep] for k, v in chunk.items()}
                x, y = predict_xy(est, chunk)
                px.append(np.asarray(x[:, col], dtype=np.float64))
                py.append(np.asarray(y[:, col], dtype=np.float64))
                w.append(wepl_mm(chunk["energy_in_MeV"], chunk["energy_out_MeV"]))
                dth.append(chunk["theta_out_rad"] - chunk["theta_in_rad"])
                dph.append(chunk["phi_out_rad"] - chunk["phi_in_rad"])
        finally:
            close()
        meta_tracks = reader.meta
    px, py, w, a1, a2 = (np.concatenate(a) if a else np.zeros(0) for a in (px, py, w, dth, dph))
    if w.size == 0:
        raise PPNNError(f"{tracks_path}: no tracks" + ("" if run is None else f" in run {run}"))
    fx = field_x_mm or (float(np.floor(px.min())), float(np.ceil(px.max())))
    fy = field_y_mm or (float(np.floor(py.min())), float(np.ceil(py.max())))
    for name, (lo, hi) in (("field_x_mm", fx), ("field_y_mm", fy)):
        if not hi - lo >= pixel_mm:
            raise PPNNError(f"{name}: expected hi - lo >= pixel_mm = {pixel_mm:g}, got {lo:g} {hi:g}")
    nx, ny = int(round((fx[1] - fx[0]) / pixel_mm)), int(round((fy[1] - fy[0]) / pixel_mm))
    xe, ye = fx[0] + pixel_mm * np.arange(nx + 1), fy[0] + pixel_mm * np.arange(ny + 1)
    ix = np.floor((px - xe[0]) / pixel_mm).astype(np.int64)
    iy = np.floor((py - ye[0]) / pixel_mm).astype(np.int64)
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    pix = np.where(inside, iy * nx + ix, -1)
    mean, cnt, _ = robust_bin_mean(pix, w, nx * ny, cut_variables=[a1, a2], n_sigma=n_sigma)
    prof = np.where((ix >= 0) & (ix < nx), ix, -1)
    pmean, pcnt, _ = robust_bin_mean(prof, w, nx, cut_variables=[a1, a2], n_sigma=n_sigma)
    meta = {
        "format": RADIOGRAPH_FORMAT, "source_tracks": str(tracks_path), "method": method,
        "estimator": to_jsonable(estimator_metadata(est)), "mlp_calibration": note,
        "depth_mm": float(depth_mm), "pixel_mm": float(pixel_mm), "n_sigma": float(n_sigma),
        "depth_step_mm": depth_step_mm, "run": run, "tracks_phantom": meta_tracks.phantom, "energy_MeV": meta_tracks.energy_MeV,
        "seed": meta_tracks.seed, "protons_in_file": int(w.size), "protons_in_image": int(inside.sum()),
        "protons_kept": int(cnt.sum()), "truth": "none: a track set carries no phantom map (wepl_true_mm is NaN)",
        "wall_time_s": round(time.perf_counter() - t0, 3), "software_version": __version__,
        "binning": "WEPL at the pixel where the estimated path crosses depth_mm (Collins-Fekete 2016); "
                   f"per-pixel robust {n_sigma:g} sigma cuts on WEPL and exit-angle changes",
    }  # fmt: skip
    nan_img = np.full((ny, nx), np.nan)
    return Radiograph(mean.reshape(ny, nx), nan_img, cnt.reshape(ny, nx), xe, ye, 0.5 * (xe[1:] + xe[:-1]),
                      pmean, np.full(nx, np.nan), pcnt, float(pixel_mm), float(depth_mm), meta)
