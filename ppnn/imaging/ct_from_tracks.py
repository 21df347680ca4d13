"""A CT slice of an existing track set (an imported GATE scan): each run is one projection.

Where :func:`ppnn.imaging.ct.make_ct` simulates its own rotating phantom, this takes
the protons of a track-set file whose tracks carry a ``run_id`` (``ppnn import-gate``
keeps GATE's RunID): run ``r`` is the projection at angle ``theta_r`` (the object
rotated by ``theta_r`` about the y axis through the rotation centre, the convention of
:func:`ppnn.sim.voxel_phantom.object_to_beam`: an object point at ``(x, z)`` relative
to the centre is seen in the beam frame at ``(x cos - z sin, x sin + z cos)``).  The
angle of a run comes from a step (``(r - first) * step + offset``), a table
(run -> degrees) or, when neither is given, the track set's own ``angle_rad``.

Per run, exactly as the phantom CT (the same functions of :mod:`ppnn.imaging.ct`):
each proton's WEPL from its entry and exit energies (:func:`ppnn.imaging.wepl.wepl_mm`),
its path from any registered estimator on the reconstruction depths (a two-plane scan
on the ``depth_step_mm`` grid, :func:`ppnn.reco.grid.on_depth_grid`, as the radiograph
of a track set), robust 3-sigma cuts per detector bin on WEPL and the exit-angle
changes in blocks of at most ``chunk_size`` protons (:func:`~ppnn.imaging.distance_driven.bin_along_paths`),
distance-driven binning into one projection per depth plane (Rit et al., Med. Phys. 40
(2013) 031103), ramp filter and back-projection (:func:`~ppnn.imaging.distance_driven.ramp_filter`,
:func:`~ppnn.imaging.distance_driven.dd_backproject`), and scikit-image's FBP and SART of the
central sinogram (:func:`~ppnn.imaging.ct.central_reconstructions`).

The back-projection weight of each projection is its share of the angular range folded
onto 0-180 degrees (half the gaps to its neighbours, shared by the angles that fold onto
the same one; the weights sum to pi): ``pi / n_angles`` each for equally spaced angles
over 360 (or 180) degrees, as the phantom CT.

What is reconstructed is ``RSP - background_rsp`` (the matter that fills the whole beam
slab at every angle: 0 for a phantom in air or vacuum between the planes, as GATE's
protonct; 1 for a phantom standing in a water tank as wide as the slab).  A track set
carries no phantom map: the slice has no ``rsp_true`` (the meta and the file say so).
Units: mm, MeV, rad (angles in degrees where the name says so).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from ppnn import __version__
from ppnn.core.errors import PPNNError
from ppnn.core.jsonable import to_jsonable
from ppnn.imaging.ct import CT_FORMAT, CTSlice, central_reconstructions
from ppnn.imaging.distance_driven import FILTERS, bin_along_paths, dd_backproject, mean_projection, ramp_filter
from ppnn.imaging.wepl import wepl_mm
from ppnn.io.trackset import open_trackset
from ppnn.nn.shipped import select_shipped_model
from ppnn.reco.base import estimator_metadata
from ppnn.reco.grid import on_depth_grid
from ppnn.reco.pipeline import entry_energy_for, fields_for, predict_xy
from ppnn.reco.registry import ESTIMATORS, estimator_for_tracks

__all__ = ["ScanCTConfig", "ct_from_tracks", "angle_weights_rad", "check_angle_coverage"]

NO_TRUTH = "none: a track set carries no phantom map (rsp_true not written)"
_FOLD_TOL_DEG = 1e-6  # angles closer than this (folded onto 0-180 deg) are the same line
_MAX_GAP_FACTOR = 3.0  # refuse a largest folded gap above this many typical gaps ...
_MAX_GAP_FLOOR_DEG = 2.0  # ... and above this many degrees (a few missing projections are fine)


@dataclass(frozen=True)
class ScanCTConfig:
    """The reconstruction of a CT slice from a track set's runs (validated on construction).

    Parameters
    ----------
    method : str
        A registered estimator (``slp``, ``csp``, ``mlp``, ``ppnn``, ...).
    runs : (first, stop) or None
        Only runs ``first <= run < stop`` (every one of them must have protons); None: every run.
    angle_step_deg, angle_offset_deg : float
        Angle of run r: ``(r - first) * step + offset`` deg, ``first`` the first run used.
    angles_deg : mapping run -> deg, optional
        A table instead of a step (every run used must be in it).  Neither: the track set's ``angle_rad``.
    depth_step_mm : float, optional
        Reconstruction grid step, mm (required for a two-plane set; must divide its thickness).
    pixel_mm : float > 0
        Detector bin and image pixel, mm.
    field_half_mm : float >= 2 pixel_mm
        The detector and the reconstructed square span +-field_half_mm around the rotation axis, mm.
    center_x_mm, center_depth_mm : float
        Rotation axis in the beam frame: lateral position (default 0) and depth from the
        entrance plane (default None: mid-way between the planes), mm.
    slice_y_mm : (lo, hi) or None
        Only protons whose estimated path crosses the rotation-axis depth at lo <= y < hi, mm.
    background_rsp : float >= 0
        RSP of what fills the beam slab around the object (0: air/vacuum; 1: a water tank).
    n_sigma : float >= 0
        Cut width, robust sigmas (0: none).
    filter_name : one of :data:`ppnn.imaging.distance_driven.FILTERS`
    sart_iterations : int >= 1
    model, mlp_coeffs : str or None
        As ``ppnn reconstruct``; ``ppnn*`` methods without a model take the shipped one that fits the
        set (:func:`ppnn.nn.shipped.select_shipped_model`).
    chunk_size : int >= 1
        Protons per block (cuts are per projection and block, as the phantom CT's transport chunks).
    """

    method: str = "mlp"
    runs: tuple[int, int] | None = None
    angle_step_deg: float | None = None
    angle_offset_deg: float = 0.0
    angles_deg: Mapping[int, float] | None = None
    depth_step_mm: float | None = None
    pixel_mm: float = 1.0
    field_half_mm: float = 80.0
    center_x_mm: float = 0.0
    center_depth_mm: float | None = None
    slice_y_mm: tuple[float, float] | None = None
    background_rsp: float = 0.0
    n_sigma: float = 3.0
    filter_name: str = "shepp-logan"
    sart_iterations: int = 8
    model: str | None = None
    mlp_coeffs: str | None = None
    chunk_size: int = 100_000

    def __post_init__(self) -> None:
        def finite(name: str, v: object) -> float:
            try:
                f = float(v)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise PPNNError(f"{name} must be a number, got {v!r}") from None
            if not math.isfinite(f):
                raise PPNNError(f"{name} must be finite, got {v!r}")
            return f

        if self.runs is not None:
            a, b = (int(x) for x in self.runs)
            if not 0 <= a < b:
                raise PPNNError(f"--runs must be FIRST:STOP with 0 <= FIRST < STOP, got {a}:{b}")
            object.__setattr__(self, "runs", (a, b))
        if self.angle_step_deg is not None and self.angles_deg is not None:
            raise PPNNError("give --angle-step-deg or --angles, not both")
        if self.angle_step_deg is not None:
            step = finite("--angle-step-deg", self.angle_step_deg)
            if step == 0:
                raise PPNNError("--angle-step-deg must not be 0")
            object.__setattr__(self, "angle_step_deg", step)
        object.__setattr__(self, "angle_offset_deg", finite("--angle-offset-deg", self.angle_offset_deg))
        if self.angles_deg is not None:
            table = {int(k): finite(f"the angle of run {k}", v) for k, v in dict(self.angles_deg).items()}
            if not table:
                raise PPNNError("the angle table is empty")
            object.__setattr__(self, "angles_deg", table)
        for name in ("pixel_mm", "field_half_mm"):
            v = finite(name, getattr(self, name))
            if not v > 0:
                raise PPNNError(f"{name} must be > 0 mm, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if self.field_half_mm < 2 * self.pixel_mm:
            raise PPNNError("field_half_mm must cover at least two pixels")
        object.__setattr__(self, "center_x_mm", finite("center_x_mm", self.center_x_mm))
        if self.center_depth_mm is not None:
            object.__setattr__(self, "center_depth_mm", finite("center_depth_mm", self.center_depth_mm))
        if self.slice_y_mm is not None:
            lo, hi = (finite("slice_y_mm", v) for v in self.slice_y_mm)
            if not hi > lo:
                raise PPNNError(f"slice_y_mm: expected LO < HI, got {lo:g} {hi:g}")
            object.__setattr__(self, "slice_y_mm", (lo, hi))
        b = finite("background_rsp", self.background_rsp)
        if b < 0:
            raise PPNNError(f"background_rsp must be >= 0, got {b:g}")
        object.__setattr__(self, "background_rsp", b)
        if not (math.isfinite(float(self.n_sigma)) and self.n_sigma >= 0):
            raise PPNNError(f"n_sigma must be >= 0, got {self.n_sigma!r}")
        if self.filter_name not in FILTERS:
            raise PPNNError(f"filter_name must be one of {', '.join(FILTERS)}, got {self.filter_name!r}")
        if isinstance(self.sart_iterations, bool) or not isinstance(self.sart_iterations, int) or self.sart_iterations < 1:
            raise PPNNError(f"sart_iterations must be an int >= 1, got {self.sart_iterations!r}")
        if isinstance(self.chunk_size, bool) or not isinstance(self.chunk_size, int) or self.chunk_size < 1:
            raise PPNNError(f"chunk_size must be an int >= 1, got {self.chunk_size!r}")

    @property
    def n_u(self) -> int:
        """Detector bins (odd: bin (n_u - 1)/2 is centred on the rotation axis)."""
        return 2 * int(round(self.field_half_mm / self.pixel_mm)) + 1

    def to_json_dict(self) -> dict:
        """JSON-able description."""
        d = asdict(self)
        if self.angles_deg is not None:
            d["angles_deg"] = {str(k): v for k, v in self.angles_deg.items()}
        return d


def _folded(angles_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique angles folded onto [0, 180) deg (sorted) and, per input angle, the index of its folded one."""
    f = np.mod(np.asarray(angles_deg, dtype=np.float64), 180.0)
    f = np.where(f > 180.0 - _FOLD_TOL_DEG, 0.0, f)
    order = np.argsort(f, kind="stable")
    fs = f[order]
    new = np.r_[True, np.diff(fs) > _FOLD_TOL_DEG]
    group = np.cumsum(new) - 1
    which = np.empty(f.size, dtype=np.int64)
    which[order] = group
    return fs[new], which


def check_angle_coverage(angles_deg: np.ndarray) -> None:
    """Refuse (one line) projection angles that do not cover 180 (or 360) degrees.

    The angles folded onto [0, 180) deg must leave no gap wider than both
    ``3 x`` their median gap and 2 deg (a limited-angle scan, or a wrong angle step).
    """
    u, _ = _folded(angles_deg)
    if u.size < 2:
        raise PPNNError(f"the {np.size(angles_deg)} projection angle(s) are all one line: a CT slice needs "
                        "angles over 180 or 360 degrees (check --angle-step-deg / --angles)")
    gaps = np.diff(np.r_[u, u[0] + 180.0])
    typical, worst = float(np.median(gaps)), float(gaps.max())
    if worst > _MAX_GAP_FACTOR * typical and worst > _MAX_GAP_FLOOR_DEG:
        a = np.asarray(angles_deg, dtype=np.float64)
        raise PPNNError(f"the projection angles ({a.min():g} to {a.max():g} deg) do not cover 180 or 360 degrees: "
                        f"folded onto 0-180 deg they leave a {worst:.3g} deg gap (typical {typical:.3g} deg); "
                        "check --angle-step-deg / --angles")


def angle_weights_rad(angles_deg: np.ndarray) -> np.ndarray:
    """(K,) back-projection weight of each projection, rad (sum pi): see the module docstring."""
    u, which = _folded(angles_deg)
    gaps = np.deg2rad(np.diff(np.r_[u, u[0] + 180.0]))
    share = 0.5 * (gaps + np.roll(gaps, 1))  # half the gaps to the next and the previous folded angle
    count = np.bincount(which, minlength=u.size)
    return share[which] / count[which]


def _run_angles_deg(cfg: ScanCTConfig, runs: np.ndarray, stored: dict[int, float] | None, where: str) -> tuple[np.ndarray, str]:
    """(K,) angle of each run, deg, and where it came from."""
    if cfg.angles_deg is not None:
        missing = [int(r) for r in runs if int(r) not in cfg.angles_deg]
        if missing:
            raise PPNNError(f"the angle table has no angle for run(s) {missing[:10]}{' ...' if len(missing) > 10 else ''}")
        return np.array([cfg.angles_deg[int(r)] for r in runs]), "table"
    if cfg.angle_step_deg is not None:
        first = runs[0] if cfg.runs is None else cfg.runs[0]
        return (runs - first) * cfg.angle_step_deg + cfg.angle_offset_deg, \
            f"(run - {int(first)}) x {cfg.angle_step_deg:g} + {cfg.angle_offset_deg:g} deg"
    if stored is None:
        raise PPNNError(f"{where}: the track set stores no projection angles: give --angle-step-deg or --angles")
    return np.array([stored[int(r)] for r in runs]) + cfg.angle_offset_deg, "the track set's angle_rad"


def _stored_angles_deg(reader, run_id: np.ndarray, runs: np.ndarray, where: str) -> dict[int, float] | None:
    """The track set's angle per run (deg), None without ``angle_rad``; refuses a run with two angles."""
    if "angle_rad" not in reader.optional_fields:
        return None
    ang = reader.read_fields(slice(0, reader.n_tracks), ["angle_rad"])["angle_rad"].astype(np.float64)
    lo = np.full(runs.size, np.inf)
    hi = np.full(runs.size, -np.inf)
    k = np.searchsorted(runs, run_id)
    np.minimum.at(lo, k, ang)
    np.maximum.at(hi, k, ang)
    bad = np.flatnonzero(hi - lo > 1e-6)
    if bad.size:
        raise PPNNError(f"{where}: run {int(runs[bad[0]])} has tracks at different angles: give --angle-step-deg or --angles")
    return {int(r): math.degrees(float(a)) for r, a in zip(runs, lo, strict=True)}


def _select_runs(reader: Any, cfg: ScanCTConfig, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(run_id, runs, present)``: every track's run, the runs the slice uses (sorted), the runs the file has.

    Bad input (no ``run_id``, no tracks, no run in ``cfg.runs``, a run without protons, fewer than two
    runs) -> :class:`PPNNError` with one line."""
    if "run_id" not in reader.optional_fields:
        raise PPNNError(f"{where}: no run_id per track (not an imported scan: import-gate keeps GATE's RunID, "
                        "one run per projection)")
    run_id = reader.read_fields(slice(0, reader.n_tracks), ["run_id"])["run_id"]
    present = np.unique(run_id)
    if present.size == 0:
        raise PPNNError(f"{where}: no tracks")
    span = f"runs {int(present[0])}..{int(present[-1])}"
    if cfg.runs is not None:
        a, b = cfg.runs
        runs = present[(present >= a) & (present < b)]
        if runs.size == 0:
            raise PPNNError(f"{where}: no run in --runs {a}:{b} (the file has {span})")
        expected = np.arange(a, b)
    else:
        runs = present
        expected = np.arange(present[0], present[-1] + 1)
    empty = np.setdiff1d(expected, runs)
    if empty.size:
        raise PPNNError(f"{where}: run(s) {empty[:10].tolist()}{' ...' if empty.size > 10 else ''} have no protons "
                        f"(the file has {present.size} of {span}): every projection needs protons; choose the "
                        "runs with --runs")
    if runs.size < 2:
        raise PPNNError(f"{where}: {runs.size} run: a CT slice needs projections at two or more angles")
    return run_id, runs, present


def _scan_estimator(reader: Any, cfg: ScanCTConfig, where: str) -> tuple[Any, Any, np.ndarray]:
    """``(estimator, mlp_calibration_note, planes_mm)`` for the track set's depth grid; the planes must be
    equally spaced (else :class:`PPNNError`)."""
    grid = on_depth_grid(reader, cfg.depth_step_mm, where=f"{where}: ")
    model = cfg.model
    if model is None and cfg.method in ESTIMATORS and ESTIMATORS[cfg.method].needs_model:
        # the shipped model for this set's energy, depths, phantom and physics (the CLI's rule)
        model = select_shipped_model(energy_MeV=reader.meta.energy_MeV, z_mm=grid.z_mm,
                                     phantom=reader.meta.phantom, physics=reader.meta.physics)
    est, note = estimator_for_tracks(cfg.method, grid, model=model, mlp_coeffs=cfg.mlp_coeffs)
    t_planes = np.asarray(est.z_mm, dtype=np.float64)
    dz = np.diff(t_planes)
    if not np.allclose(dz, dz[0], rtol=0, atol=1e-9):
        raise PPNNError(f"{where}: the reconstruction depths are not equally spaced (the last step is "
                        f"{dz[-1]:g} mm, the others {dz[0]:g} mm): choose a --depth-step-mm that divides "
                        f"{t_planes[-1]:g} mm")
    return est, note, t_planes


def _bin_run(reader: Any, est: Any, cfg: ScanCTConfig, idx: np.ndarray, names: tuple[str, ...], e_in: Any,
             d_c: int, u0: float, sums: tuple[np.ndarray, np.ndarray], timers: dict[str, float]) -> tuple[int, int]:
    """Bin the protons ``idx`` (ascending rows) of one run along their paths into ``sums`` (in place).

    Returns ``(protons_in_slice, protons_kept)``; ``timers`` gains the path and binning seconds."""
    n_in_slice = n_kept = 0
    s_w, s_n = sums
    for s in range(0, idx.size, cfg.chunk_size):
        part = idx[s:s + cfg.chunk_size]
        rows = slice(int(part[0]), int(part[-1]) + 1) if part[-1] - part[0] + 1 == part.size else part
        chunk = reader.read_fields(rows, names, row0=int(part[0]))
        t1 = time.perf_counter()
        xs, ys = predict_xy(est, chunk, energy_in_MeV=e_in)
        timers["path_time_s"] += time.perf_counter() - t1
        t1 = time.perf_counter()
        w = wepl_mm(chunk["energy_in_MeV"], chunk["energy_out_MeV"])
        cuts = [w, chunk["theta_out_rad"] - chunk["theta_in_rad"], chunk["phi_out_rad"] - chunk["phi_in_rad"]]
        xs = np.asarray(xs, dtype=np.float64)
        if cfg.slice_y_mm is not None:
            yc = np.asarray(ys)[:, d_c]
            sel = (yc >= cfg.slice_y_mm[0]) & (yc < cfg.slice_y_mm[1])
            xs, w, cuts = xs[sel], w[sel], [c[sel] for c in cuts]
        n_in_slice += int(w.size)
        n_kept += bin_along_paths(xs, w, cuts, d_c, u0, cfg.pixel_mm, cfg.n_sigma, s_w, s_n)
        timers["binning_time_s"] += time.perf_counter() - t1
    return n_in_slice, n_kept


def ct_from_tracks(tracks_path: str | os.PathLike, config: ScanCTConfig, *,
                   progress: bool | Callable[[int, int], None] = False) -> CTSlice:
    """Reconstruct a CT slice from the runs of a track set (see the module docstring).

    Parameters
    ----------
    tracks_path : a ppnn track-set file whose tracks carry ``run_id`` (``ppnn import-gate``).
    config : ScanCTConfig
    progress : True for a tqdm bar over the projections, or a callable ``(done, total)``.

    Returns
    -------
    CTSlice: ``rsp`` (n_u, n_u) (rows z, columns x, object frame at angle 0), ``rsp_true``
    None, ``extra`` (``rsp_fbp_central``, ``rsp_sart``), the central sinogram (n_u, K), meta.

    Bad input (no ``run_id``, unknown runs, a run without protons, an angle table without a
    run, angles not covering 180/360 degrees, a grid that is not equally spaced) ->
    :class:`PPNNError` with one line.
    """
    cfg = config
    t0 = time.perf_counter()
    where = str(tracks_path)
    timers = {"path_time_s": 0.0, "binning_time_s": 0.0, "backprojection_time_s": 0.0}
    with open_trackset(tracks_path) as reader:
        run_id, runs, present = _select_runs(reader, cfg, where)
        need_stored = cfg.angles_deg is None and cfg.angle_step_deg is None
        stored = _stored_angles_deg(reader, run_id, present, where) if need_stored else None
        angles_deg, angle_source = _run_angles_deg(cfg, runs, stored, where)
        check_angle_coverage(angles_deg)
        weights = angle_weights_rad(angles_deg)
        est, note, t_planes = _scan_estimator(reader, cfg, where)
        L = float(t_planes[-1])
        cx = cfg.center_x_mm
        cz = 0.5 * L if cfg.center_depth_mm is None else cfg.center_depth_mm
        if not 0.0 <= cz <= L:
            raise PPNNError(f"center_depth_mm {cz:g} is outside the planes (0 to {L:g} mm)")
        d_c = int(np.argmin(np.abs(t_planes - cz)))
        n_u, du = cfg.n_u, cfg.pixel_mm
        u_c = cx + (np.arange(n_u) - (n_u - 1) / 2) * du  # detector-bin centres, beam-frame x, mm
        u0 = float(u_c[0] - 0.5 * du)
        x_img, z_img = u_c, cz + (u_c - cx)
        b = cfg.background_rsp
        names = tuple(dict.fromkeys((*fields_for(est, reader), "energy_in_MeV", "energy_out_MeV")))
        e_in = entry_energy_for(reader)

        order = np.argsort(run_id, kind="stable")
        bounds = np.searchsorted(run_id[order], runs)
        counts = np.searchsorted(run_id[order], runs, side="right") - bounds
        image = np.zeros((n_u, n_u))
        sino = np.zeros((n_u, runs.size))
        n_kept = n_in_slice = 0
        bar = tqdm(total=runs.size, unit="proj", desc=f"ct {cfg.method}", leave=False) if progress is True else None
        try:
            for k in range(runs.size):
                idx = order[bounds[k]:bounds[k] + counts[k]]  # ascending (stable sort)
                sums = (np.zeros((t_planes.size, n_u)), np.zeros((t_planes.size, n_u)))
                n_slice_k, n_kept_k = _bin_run(reader, est, cfg, idx, names, e_in, d_c, u0, sums, timers)
                n_in_slice += n_slice_k
                n_kept += n_kept_k
                t1 = time.perf_counter()
                q = mean_projection(sums[0], sums[1], b * L)
                sino[:, k] = q[d_c]
                image += weights[k] * dd_backproject(ramp_filter(q, du, cfg.filter_name), t_planes, u_c,
                                                     math.radians(float(angles_deg[k])), x_img, z_img, (cx, cz))
                timers["backprojection_time_s"] += time.perf_counter() - t1
                if bar is not None:
                    bar.update(1)
                elif callable(progress):
                    progress(k + 1, runs.size)
        finally:
            if bar is not None:
                bar.close()
        meta_tracks = reader.meta
        n_file = int(reader.n_tracks)
    if n_in_slice == 0:
        raise PPNNError(f"{where}: no proton crosses the slice y in {cfg.slice_y_mm}")
    t1 = time.perf_counter()
    fbp_c, sart = central_reconstructions(sino, angles_deg, du, cfg.filter_name, cfg.sart_iterations)
    t_lib = time.perf_counter() - t1
    meta = {
        "format": CT_FORMAT, "source_tracks": where, "config": to_jsonable(cfg.to_json_dict()),
        "estimator": to_jsonable(estimator_metadata(est)), "mlp_calibration": note, "method": cfg.method,
        "runs": [int(runs[0]), int(runs[-1]) + 1], "n_angles": int(runs.size), "angle_source": angle_source,
        "angles_deg": [float(a) for a in angles_deg], "rotation_center_mm": [cx, cz],
        "depth_planes_mm": [float(t_planes[0]), float(t_planes[-1]), int(t_planes.size)],
        "tracks_phantom": meta_tracks.phantom, "energy_MeV": meta_tracks.energy_MeV, "seed": meta_tracks.seed,
        "protons_in_file": n_file, "protons_used": int(counts.sum()), "protons_in_slice": n_in_slice,
        "protons_kept": n_kept, "background_rsp": b, "truth": NO_TRUTH,
        "algorithm": "fbp (distance-driven, Rit et al. 2013)", "wall_time_s": round(time.perf_counter() - t0, 3),
        **{k: round(v, 3) for k, v in timers.items()},
        "library_reconstruction_time_s": round(t_lib, 3), "software_version": __version__,
    }  # fmt: skip
    return CTSlice(image + b, None, {"rsp_fbp_central": fbp_c + b, "rsp_sart": sart + b}, sino, x_img, z_img, du, meta)
