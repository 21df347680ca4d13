"""How well the learned path for any object does against the MLP on the same segments (held-out Monte Carlo).

Two kinds of cases, full physics, seeds never used in training:

* **water of any thickness** (``water-T``): the slab transport through T mm of water, 1 mm planes;
  the segment is the whole box; the MLP has the built-in water coefficients where they cover T,
  else a fit to the CSDA 1/(beta^2 p^2) of water over the box (:func:`box_mlp_coefficients`);
* **objects in air** (``ctp404-air``, ``forbild-head``): the voxel transport of a CT field at
  ``n_angles`` angles, the Monte Carlo scoring 1 mm planes (the truth); each proton's segment from
  the phantom's known hull (:func:`ppnn.imaging.hull.hull_segments`); the MLP of each segment
  (:func:`ppnn.reco.segments.segment_paths`, its coefficients for water of the hull's largest chord,
  as a user calibrates the MLP to the object) and the learned path on it
  (:class:`ppnn.imaging.hull.HullPaths`), straight lines in air.

Per case: the RMSE (mm, both projections) of each method against the true position inside the
segments, per depth bin of the normalised depth ``t = (z - z_a) / (z_b - z_a)`` (10 bins; the water
cases: their 1 mm planes are the depths), without cuts and with 3-sigma cuts on the cut variables
(:class:`ppnn.eval.cuts.SigmaCut`: exit energy and angles for water, the angles for objects in air,
where the exit energy depends on the chord); the learned path's +-1 sigma coverage (fraction of
|error| <= its predicted sigma) inside the segments.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import SigmaCut, cut_deviations
from ppnn.imaging.ct import CTConfig
from ppnn.imaging.hull import HullPaths, hull_segments, phantom_hull
from ppnn.imaging.path_models import PathModel, block_inputs
from ppnn.reco.mlp_coefficients import MLPCoefficients, coefficients_for, csda_inv_beta2p2_MeV2, fit_mlp_coefficients
from ppnn.reco.ppnn_segment import SegmentEstimator
from ppnn.reco.segments import segment_paths
from ppnn.sim.phantom import water_phantom
from ppnn.sim.transport import plane_depths_mm, simulate
from ppnn.sim.transport_config import SimulationConfig
from ppnn.sim.voxel_transport import iterate_voxel

__all__ = ["DEPTH_BINS", "box_mlp_coefficients", "water_case", "object_case", "case_goals"]

#: normalised-depth bins of the objects in air
DEPTH_BINS = 10


def box_mlp_coefficients(energy_MeV: float, thickness_mm: float) -> MLPCoefficients:
    """The MLP's water coefficients for a box of ``thickness_mm``: built in where they cover it, else
    fitted (about 5 mm steps, the last at the exit) to the CSDA 1/(beta^2 p^2) of water over the box."""
    planes = plane_depths_mm(thickness_mm, 1.0)
    c, _ = coefficients_for(energy_MeV, z_mm=planes)
    if c.depth_range_mm[1] < thickness_mm - 1e-6:
        step = thickness_mm / max(6, round(thickness_mm / 5.0))
        c = fit_mlp_coefficients(planes, csda_inv_beta2p2_MeV2(planes, energy_MeV), step, energy_MeV=energy_MeV,
                                 source="fit to 1/(beta^2 p^2) of the CSDA energy in water over the box")
    return c


class _Acc:
    """Sums of squared errors per (method, cut, bin) and the coverage counts."""

    def __init__(self, n_bins: int) -> None:
        self.sq = {k: np.zeros(n_bins) for k in ("mlp", "learned", "mlp_cut", "learned_cut")}
        self.n = {k: np.zeros(n_bins) for k in ("all", "cut")}
        self.covered = 0.0
        self.counted = 0.0

    def add(self, bins: np.ndarray, inside: np.ndarray, keep: np.ndarray, e_mlp: np.ndarray, e_nn: np.ndarray,
            sigma: np.ndarray) -> None:
        nb = self.n["all"].size
        for cut, rows in (("", inside), ("_cut", inside & keep[:, None])):
            b = bins[rows]
            self.n["cut" if cut else "all"] += np.bincount(b, minlength=nb)
            self.sq["mlp" + cut] += np.bincount(b, weights=e_mlp[rows] ** 2, minlength=nb)
            self.sq["learned" + cut] += np.bincount(b, weights=e_nn[rows] ** 2, minlength=nb)
        self.covered += float(np.count_nonzero(np.abs(e_nn[inside]) <= sigma[inside]))
        self.counted += float(np.count_nonzero(inside))

    def result(self, depth: list[float]) -> dict[str, Any]:
        rm = {k: np.sqrt(v / np.maximum(self.n["cut" if k.endswith("_cut") else "all"], 1)) for k, v in self.sq.items()}
        return {"depth": depth, "samples": self.n["all"].tolist(), "samples_cut": self.n["cut"].tolist(),
                "rmse_mm": {k: v.tolist() for k, v in rm.items()},
                "coverage_1sigma": self.covered / max(self.counted, 1.0), **case_goals(rm)}


def case_goals(rmse: dict[str, np.ndarray]) -> dict[str, Any]:
    """Ratios learned / MLP per bin: the worst without cuts (goal <= 1) and with cuts (goal <= 1.01)."""
    r0 = np.asarray(rmse["learned"]) / np.asarray(rmse["mlp"])
    r3 = np.asarray(rmse["learned_cut"]) / np.asarray(rmse["mlp_cut"])
    return {"worst_ratio": float(np.nanmax(r0)), "worst_ratio_cut": float(np.nanmax(r3)),
            "mean_ratio": float(np.nanmean(r0)), "mean_ratio_cut": float(np.nanmean(r3)),
            "bins_above_mlp": int(np.count_nonzero(r0 > 1.0)), "bins_above_1pc_cut": int(np.count_nonzero(r3 > 1.01))}


def water_case(model: str | Path, thickness_mm: float, *, n_protons: int, seed: int, energy_MeV: float = 200.0,
               physics: str = "full") -> dict[str, Any]:
    """The water case of ``thickness_mm`` (module docstring); RMSE per 1 mm plane."""
    t0 = time.perf_counter()
    ts = simulate(SimulationConfig(water_phantom(thickness_mm), energy_MeV, physics, int(n_protons), int(seed)))
    z = np.asarray(ts.z_mm, dtype=np.float64)
    n = ts.x_mm.shape[0]
    est = SegmentEstimator(model, z, energy_MeV=energy_MeV)
    coeffs = box_mlp_coefficients(energy_MeV, thickness_mm)
    za, zb = np.full(n, z[0]), np.full(n, z[-1])
    dev = cut_deviations(ts)
    keep = SigmaCut.fit(dev).mask(3.0, dev)
    acc = _Acc(z.size - 2)
    bins = np.broadcast_to(np.arange(z.size - 2), (n, z.size - 2))
    inside = np.ones((n, z.size - 2), bool)
    for own, other in ((("x", "theta"), ("y", "phi")), (("y", "phi"), ("x", "theta"))):
        meas = {a: (getattr(ts, f"{a[0]}_mm")[:, 0], getattr(ts, f"{a[1]}_in_rad"), getattr(ts, f"{a[0]}_mm")[:, -1],
                    getattr(ts, f"{a[1]}_out_rad")) for a in (own, other)}
        truth = np.asarray(getattr(ts, f"{own[0]}_mm"), dtype=np.float64)[:, 1:-1]
        mlp = segment_paths("mlp", z, *meas[own], za, zb, coefficients=coeffs)[:, 1:-1]
        pos, sig = est.segment(meas[own], meas[other], ts.energy_out_MeV, za, zb, with_sigma=True)
        acc.add(bins, inside, keep, mlp - truth, pos[:, 1:-1] - truth, sig[:, 1:-1])
    out = acc.result((z[1:-1] - z[0]).tolist())
    return {"case": f"water-{thickness_mm:g}", "kind": "water", "thickness_mm": float(thickness_mm), "seed": int(seed),
            "energy_MeV": energy_MeV, "protons_simulated": int(n_protons), "tracks": int(n),
            "kept_3sigma": float(keep.mean()), "mlp_coefficients": coeffs.source,
            "seconds": round(time.perf_counter() - t0, 1), **out}


def object_case(model: str | Path, phantom: str, *, n_protons: int, n_angles: int, seed: int,
                energy_MeV: float = 200.0, field_half_mm: float = 80.0, physics: str = "full") -> dict[str, Any]:
    """The object-in-air case of ``phantom`` (module docstring); RMSE per normalised-depth bin."""
    t0 = time.perf_counter()
    cfg = CTConfig(phantom, "true", int(n_protons), int(n_angles), int(seed), energy_MeV, physics, 1.0,
                   field_half_mm=field_half_mm, chunk_size=50_000, hull="known")
    ph = cfg.phantom
    z = plane_depths_mm(ph.thickness_mm, 1.0)
    hull = phantom_hull(ph)
    outline = hull.outline_mm()
    chord_mm = float(np.max(np.linalg.norm(outline[:, None, :] - outline[None, :, :], axis=-1)))
    coeffs = box_mlp_coefficients(energy_MeV, min(chord_mm, ph.thickness_mm))
    learned = HullPaths(PathModel("ppnn-plus", z, SegmentEstimator(model, z, energy_MeV=energy_MeV)), hull,
                        ph.rotation_center_mm)
    acc = _Acc(DEPTH_BINS)
    tracks = 0
    for k in range(cfg.n_angles):
        angle = float(cfg.angles_rad[k])
        for rows, _n in iterate_voxel(cfg.simulation(k, mc_planes=True)):
            if rows["energy_out_MeV"].size == 0:
                continue
            f = block_inputs(rows)
            za, zb, hit = hull_segments(hull, f["x_in_mm"], f["theta_in_rad"], f["x_out_mm"], f["theta_out_rad"],
                                        angle_rad=angle, center_mm=ph.rotation_center_mm, z_in_mm=0.0,
                                        z_out_mm=float(z[-1]))
            dev = cut_deviations(rows)
            fits = SigmaCut.fit(dev)
            keep = SigmaCut({v: g for v, g in fits.fits.items() if v != "energy_out_MeV"},
                            fits.definition).mask(3.0, dev) & hit
            t = (z[None, :] - za[:, None]) / np.maximum(zb - za, 1e-9)[:, None]
            inside = (t > 0) & (t < 1) & hit[:, None]
            bins = np.minimum((np.clip(t, 0, 1) * DEPTH_BINS).astype(np.int64), DEPTH_BINS - 1)
            tracks += int(np.count_nonzero(hit))
            for axis in ("x", "y"):
                truth = np.asarray(rows[f"{axis}_mm"], dtype=np.float64)
                ang = "theta" if axis == "x" else "phi"
                meas = tuple(f[k][hit] for k in (f"{axis}_in_mm", f"{ang}_in_rad", f"{axis}_out_mm", f"{ang}_out_rad"))
                xm = np.zeros_like(truth)
                xm[hit] = segment_paths("mlp", z, *meas, za[hit], zb[hit], coefficients=coeffs)
                xn, sig = learned.segment_net_paths(f, za, zb, hit, axis, with_sigma=True)
                acc.add(bins, inside, keep, xm - truth, xn - truth, sig)
    if tracks == 0:
        raise PPNNError(f"segment study: no proton of {phantom} crossed its hull")
    out = acc.result(((np.arange(DEPTH_BINS) + 0.5) / DEPTH_BINS).tolist())
    return {"case": ph.name, "kind": "object in air", "seed": int(seed), "energy_MeV": energy_MeV,
            "protons_simulated": int(n_protons), "angles": int(n_angles), "tracks_in_hull": tracks,
            "hull": hull.to_json_dict(), "largest_chord_mm": chord_mm, "mlp_coefficients": coeffs.source,
            "seconds": round(time.perf_counter() - t0, 1), **out}
