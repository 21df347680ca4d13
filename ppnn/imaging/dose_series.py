"""Fluence series of one CT scan: images from nested random subsets of its protons, per estimator x policy.

One simulated scan (a :class:`~ppnn.imaging.ct.CTConfig`; its ``n_protons`` is the full count).
Every exiting proton of projection ``k`` draws ``u ~ U(0, 1)`` from a generator seeded
``(subset_seed, k)``; the subset of ``n`` protons keeps ``u < n / n_protons``.  The subsets are
nested (each one part of the next) and every point of a series sees the same physics, as if the
scan had been run at a lower fluence: the policy's per-bin cuts are computed on the subset itself.

For every method x policy x count (a policy that needs the path's predicted variance only with a
method that predicts it, PPNN+): distance-driven binning of the subset along the method's paths
(:func:`~ppnn.imaging.distance_driven.bin_along_paths`) and the ramp-filtered distance-driven back-projection
(:func:`~ppnn.imaging.distance_driven.dd_backproject`): the ``fbp`` image of :func:`~ppnn.imaging.ct.make_ct_multi`.
Figures per image (:class:`SeriesPoint`):

* RSP noise (:func:`~ppnn.imaging.fom.roi_noise_percent`, a uniform disc at the rotation centre)
  after a Gaussian post-smoothing of each width in ``smoothing_mm`` (resolution traded for noise);
* the erf-fit blur of a round insert's edge (:func:`~ppnn.imaging.fom.insert_edge_sigma_mm`), also
  at every smoothing width (NaN where the fit fails on a very noisy image);
* mean |RSP error| over the inserts (unsmoothed);
* with ``CTConfig.hull`` known or carve, each path on the object's hull (:mod:`ppnn.imaging.hull`);
* policies with a prior (``prior-likelihood``): a second pass over the same scan (same seeds: the
  same protons), each count cut against the first pass's ``sigma-3`` image of the same method and count
  (a scan at that fluence has only its own first image);
* dose: the full scan's dose (:func:`ppnn.sim.dose.slice_dose`, the slab convention of
  :func:`~ppnn.imaging.ct.make_ct_multi`) times ``n / n_protons``: the subset's expected dose (the
  subset is a random ``n / n_protons`` of the primaries; the deposit per proton averaged over 1e5 or
  more protons varies by well under 1 %).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from ppnn.core.errors import PhysicsConfigError, PPNNError
from ppnn.imaging.ct import CTConfig
from ppnn.imaging.distance_driven import bin_along_paths, dd_backproject, mean_projection, ramp_filter
from ppnn.imaging.hull import hull_paths_for
from ppnn.imaging.fom import (insert_edge_sigma_mm, insert_rsp_table, mean_abs_rsp_error_percent,
                              roi_noise_percent)
from ppnn.imaging.path_models import TRUE_PATH, block_inputs, imaging_methods, path_model
from ppnn.imaging.policies import policy_info
from ppnn.imaging.prior import wepl_through_image
from ppnn.imaging.wepl import reference_energy_MeV, rsp_of_material, true_rsp_map, wepl_mm
from ppnn.physics.materials import get_material
from ppnn.sim.dose import DoseTally, slice_dose
from ppnn.sim.scanner import entry_energy_MeV
from ppnn.sim.voxel_transport import iterate_voxel, voxel_tables

__all__ = ["SMOOTHING_MM", "EDGE_MATERIAL", "DoseSeriesConfig", "SeriesPoint", "default_counts", "densest_insert",
           "make_dose_series"]

#: default Gaussian post-smoothing widths (sigma, mm): 0 to 1.2 mm in 0.05 mm steps
SMOOTHING_MM: tuple[float, ...] = tuple(round(0.05 * i, 2) for i in range(25))


#: the insert whose edge gives the resolution by default (CTP404 in its water box)
EDGE_MATERIAL = "G4_BONE_CORTICAL_ICRP"


def densest_insert(phantom) -> str:
    """The edge material of a phantom: cortical bone when it has such an insert, else its densest insert's
    material (the sharpest edge: Teflon in the CTP404 module in air); PPNNError without inserts."""
    mats = [p.material for p in phantom.labelled("insert:")]
    if not mats:
        raise PPNNError(f"phantom {phantom.name} has no insert (the dose study needs an insert edge)")
    return EDGE_MATERIAL if EDGE_MATERIAL in mats else max(mats, key=lambda m: get_material(m).density_g_cm3)


def default_counts(n_protons: int, smallest: int = 100_000, levels: int = 5) -> tuple[int, ...]:
    """``levels`` proton counts log-spaced from ``min(smallest, n_protons // 10)`` to ``n_protons`` (distinct, ascending)."""
    lo = max(1, min(smallest, n_protons // 10))
    c = np.unique(np.round(np.geomspace(lo, n_protons, levels)).astype(np.int64))
    return tuple(int(v) for v in c)


@dataclass(frozen=True)
class DoseSeriesConfig:
    """A fluence series (see the module docstring).

    Parameters
    ----------
    ct : CTConfig
        The full scan (its ``method`` and ``policy`` are ignored).
    methods : tuple of str
        ``"true"`` or registered estimators.
    policies : tuple of str
        Policies of :mod:`ppnn.imaging.policies`.
    counts : tuple of int
        Protons of each subset, ascending, each in ``[n_angles, n_protons]`` (default :func:`default_counts`).
    subset_seed : int or None
        Seed of the subset draws (default: the scan's seed).
    smoothing_mm : tuple of float
        Gaussian post-smoothing sigmas, mm (>= 0, the first 0).
    noise_roi_mm : float
        Radius of the noise disc at the rotation centre, mm (its truth must be uniform).
    edge_material : str
        Material of the insert whose edge gives the resolution.

    Raises :class:`~ppnn.core.errors.PhysicsConfigError` naming the first bad field.
    """

    ct: CTConfig
    methods: tuple[str, ...] = ("mlp", "ppnn", TRUE_PATH)
    policies: tuple[str, ...] = ("sigma-3", "none")
    counts: tuple[int, ...] = ()
    subset_seed: int | None = None
    smoothing_mm: tuple[float, ...] = SMOOTHING_MM
    noise_roi_mm: float = 30.0
    edge_material: str = EDGE_MATERIAL

    def __post_init__(self) -> None:
        known = imaging_methods()
        for name, values in (("methods", self.methods), ("policies", self.policies)):
            if not values or len(set(values)) != len(values):
                raise PhysicsConfigError(f"{name} must be distinct and at least one, got {values!r}")
        bad = [m for m in self.methods if m not in known]
        if bad:
            raise PhysicsConfigError(f"unknown method {bad[0]!r}; known: {', '.join(known)}")
        for p in self.policies:
            try:
                policy_info(p)
            except PPNNError as e:
                raise PhysicsConfigError(str(e)) from None
        counts = self.counts or default_counts(self.ct.n_protons)
        if list(counts) != sorted(set(counts)) or counts[0] < self.ct.n_angles or counts[-1] > self.ct.n_protons:
            raise PhysicsConfigError(f"counts must be distinct, ascending and within [n_angles, n_protons] = "
                                     f"[{self.ct.n_angles}, {self.ct.n_protons}], got {tuple(counts)}")
        object.__setattr__(self, "counts", tuple(int(c) for c in counts))
        s = tuple(float(v) for v in self.smoothing_mm)
        if not s or s[0] != 0.0 or any(not (math.isfinite(v) and v >= 0) for v in s) or list(s) != sorted(set(s)):
            raise PhysicsConfigError(f"smoothing_mm must be ascending, distinct, >= 0 and start at 0, got {s}")
        object.__setattr__(self, "smoothing_mm", s)
        if not (math.isfinite(self.noise_roi_mm) and self.noise_roi_mm > 0):
            raise PhysicsConfigError(f"noise_roi_mm must be > 0, got {self.noise_roi_mm!r}")
        if any(policy_info(p).needs_prior for p in self.policies) and "sigma-3" not in self.policies:
            raise PhysicsConfigError("a policy with a prior needs sigma-3 among the policies (its first pass)")
        if not any(p.material == self.edge_material for p in self.ct.phantom.labelled("insert:")):
            raise PhysicsConfigError(f"phantom {self.ct.phantom.name} has no insert of {self.edge_material}")

    @property
    def seed(self) -> int:
        """The subset seed (the scan's seed unless given)."""
        return self.ct.seed if self.subset_seed is None else int(self.subset_seed)


@dataclass(frozen=True)
class SeriesPoint:
    """The figures of one image of a series (one method x policy x count).

    ``noise_percent`` and ``edge_sigma_mm`` are (len(smoothing_mm),): one per smoothing width.
    """

    method: str
    policy: str
    protons: int
    protons_kept: int
    dose_mean_mGy: float
    noise_percent: tuple[float, ...]
    edge_sigma_mm: tuple[float, ...]
    mean_abs_rsp_error_percent: float
    images: dict = field(default_factory=dict, repr=False, compare=False)


class _Channel:
    """Binning and back-projection state of one method x policy x count."""

    def __init__(self, n_planes: int, n_u: int) -> None:
        self.image = np.zeros((n_u, n_u))
        self.s_w = np.zeros((n_planes, n_u))
        self.s_n = np.zeros_like(self.s_w)
        self.kept = 0

    def reset(self) -> None:
        self.s_w[:] = 0.0
        self.s_n[:] = 0.0


def _bin_block(rows: dict, u: np.ndarray, paths: dict, chans: dict, cfg: DoseSeriesConfig, geo: dict,
               priors: dict | None) -> None:
    """Bin one block of exiting protons into every channel (method x count x policy); ``priors``
    (method, count) -> first-pass image for the policies that need one."""
    ct = cfg.ct
    f = block_inputs(rows, ct.scanner, geo["e_in"])  # what the scanner measured (ideal: the truth)
    w = wepl_mm(f["energy_in_MeV"], f["energy_out_MeV"])
    cuts = [w, f["theta_out_rad"] - f["theta_in_rad"], f["phi_out_rad"] - f["phi_in_rad"]]
    nuclear = rows.get("nuclear")
    for method, (pm, d_c) in paths.items():
        pols = [p for p in dict.fromkeys(k[1] for k in chans) if (method, p, cfg.counts[0]) in chans]
        if not pols:
            continue
        var = None
        needs_var = any(policy_info(p).needs_variance for p in pols)
        if geo.get("hull_paths") is not None and needs_var:
            xs, var = geo["hull_paths"][method].positions_and_variance(rows, geo["angle"])
        elif geo.get("hull_paths") is not None:
            xs = geo["hull_paths"][method].positions(rows, geo["angle"])[0]
        elif any(policy_info(p).needs_variance for p in pols):
            xs, var = pm.positions_and_variance(rows, "x")
        else:
            xs = pm.positions(rows, "x")
        for n in cfg.counts:
            sel = u < n / ct.n_protons
            xs_s, w_s = xs[sel], w[sel]
            cuts_s = [c[sel] for c in cuts]
            nuc_s = None if nuclear is None else nuclear[sel]
            var_s = None if var is None else var[sel]
            exp_s = None if priors is None else wepl_through_image(
                xs_s, pm.z_mm, priors[method, n], geo["x"], geo["z"], geo["angle"], ct.phantom.rotation_center_mm,
                geo["b"])  # fmt: skip
            for p in pols:
                ch = chans[method, p, n]
                ch.kept += bin_along_paths(xs_s, w_s, cuts_s, d_c, geo["u0"], ct.pixel_mm, 0.0, ch.s_w, ch.s_n,
                                           policy=p, nuclear=nuc_s, variance_mm2=var_s, expected_wepl_mm=exp_s)


def _scan(cfg: DoseSeriesConfig, policies: list[str], priors: dict | None,
          progress: Callable[[int], None] | None) -> tuple[dict, DoseTally, dict]:
    """Simulate the scan once; back-project every channel of ``policies`` per projection; (channels, dose
    tally, geometry).  ``progress(k)`` after projection k."""
    ct = cfg.ct
    ph = ct.phantom
    L = ph.thickness_mm
    cx, cz = ph.rotation_center_mm
    planes = np.linspace(0.0, L, int(round(L / ct.plane_mm)) + 1)
    paths = {}
    for m in cfg.methods:
        pm = path_model(m, planes, energy_MeV=ct.energy_MeV, thickness_mm=L, physics=ct.physics, model=ct.model,
                        scanner=ct.scanner, in_air=ct.hull != "none")
        paths[m] = (pm, int(np.argmin(np.abs(pm.z_mm - cz))))
    u_c = ct.u_centres_mm
    geo = {"u0": u_c[0] - 0.5 * ct.pixel_mm, "e_in": None if ct.scanner is None else entry_energy_MeV(
        ct.scanner, ct.energy_MeV), "b": rsp_of_material(ph.background, reference_energy_MeV(ct.energy_MeV, L)),
        "x": cx + u_c, "z": cz + u_c, "n_exited": 0}  # fmt: skip
    chans = {(m, p, n): _Channel(paths[m][0].z_mm.size, ct.n_u) for m in cfg.methods for p in policies
             for n in cfg.counts if paths[m][0].predicts_sigma or not policy_info(p).needs_variance}  # fmt: skip
    mc_planes = TRUE_PATH in cfg.methods
    tables = voxel_tables(ct.simulation(0, mc_planes=mc_planes))
    if ct.hull != "none":  # straight lines in air, each path between the hull points (ppnn.imaging.hull)
        geo["hull_paths"] = hull_paths_for(ct, {m: pm for m, (pm, _d) in paths.items()}, tables, mc_planes)
    dose = DoseTally(tables.grid)
    for k in range(ct.n_angles):
        rng = np.random.default_rng([cfg.seed, k])
        for ch in chans.values():
            ch.reset()
        for rows, _n in iterate_voxel(ct.simulation(k, mc_planes=mc_planes), tables=tables, dose=dose):
            m = rows["energy_out_MeV"].size
            geo["n_exited"] += m
            if m:
                geo["angle"] = float(ct.angles_rad[k])
                _bin_block(rows, rng.random(m), paths, chans, cfg, geo, priors)
        for (method, _p, _n), ch in chans.items():
            q = mean_projection(ch.s_w, ch.s_n, geo["b"] * L)
            ch.image += dd_backproject(ramp_filter(q, ct.pixel_mm, ct.filter_name), paths[method][0].z_mm, u_c,
                                       float(ct.angles_rad[k]), geo["x"], geo["z"], (cx, cz))
        if progress is not None:
            progress(k + 1)
    geo["grid"] = tables.grid
    return chans, dose, geo


def _edge_sigma(image: np.ndarray, x: np.ndarray, z: np.ndarray, cfg: DoseSeriesConfig) -> float:
    """The insert edge's erf-fit blur, mm; NaN where the fit fails (a very noisy image)."""
    try:
        return insert_edge_sigma_mm(image, x, z, cfg.ct.phantom, cfg.edge_material)
    except PPNNError:
        return math.nan


def _point(cfg: DoseSeriesConfig, key: tuple, ch: _Channel, truth: np.ndarray, geo: dict, dose_full: float,
           keep_images: bool) -> SeriesPoint:
    """The figures of one channel's image (see :class:`SeriesPoint`)."""
    ct = cfg.ct
    method, policy, n = key
    img = ch.image * (np.pi / ct.n_angles) + geo["b"]
    x, z = geo["x"], geo["z"]
    centre = ct.phantom.rotation_center_mm
    noise, edge = [], []
    for s in cfg.smoothing_mm:
        sm = img if s == 0 else ndimage.gaussian_filter(img, s / ct.pixel_mm, mode="nearest")
        noise.append(roi_noise_percent(sm, truth, x, z, centre, cfg.noise_roi_mm))
        edge.append(_edge_sigma(sm, x, z, cfg))
    err = mean_abs_rsp_error_percent(insert_rsp_table(img, truth, x, z, ct.phantom))
    return SeriesPoint(method, policy, n, ch.kept, dose_full * n / ct.n_protons, tuple(noise), tuple(edge), err,
                       {"rsp": img} if keep_images else {})


def make_dose_series(cfg: DoseSeriesConfig, *, progress: Callable[[int, int], None] | None = None,
                     keep_images: bool = False) -> dict:
    """Run the series; a JSON-able dict (``points``: one :class:`SeriesPoint` per image, as dicts).

    With ``keep_images`` the full-count images stay in ``images[(method, policy)]`` (nz, nx) and the
    truth in ``rsp_true`` (not JSON-able; pop them before writing).  ``progress(k, n_angles)`` per projection.
    """
    t0 = time.perf_counter()
    ct = cfg.ct
    first = [p for p in cfg.policies if not policy_info(p).needs_prior]
    second = [p for p in cfg.policies if policy_info(p).needs_prior]
    total = ct.n_angles * (2 if second else 1)
    chans, dose, geo = _scan(cfg, first, None, None if progress is None else lambda k: progress(k, total))
    if second:  # the same scan again (same seeds: the same protons), cut against the first pass's images
        priors = {(m, n): chans[m, "sigma-3", n].image * (np.pi / ct.n_angles) + geo["b"]
                  for m in cfg.methods for n in cfg.counts}
        more = _scan(cfg, second, priors, None if progress is None else lambda k: progress(ct.n_angles + k, total))[0]
        chans = {key: ({**chans, **more})[key] for key in sorted(
            {**chans, **more}, key=lambda q: (cfg.methods.index(q[0]), cfg.policies.index(q[1]), q[2]))}
    du = ct.pixel_mm
    cx, cz = ct.phantom.rotation_center_mm
    edges = (np.arange(ct.n_u + 1) - ct.n_u / 2) * du
    e_ref = reference_energy_MeV(ct.energy_MeV, ct.phantom.thickness_mm)
    truth = true_rsp_map(geo["grid"], cx + edges, cz + edges, energy_MeV=e_ref)
    ds = slice_dose(dose, cx + edges, cz + edges, ct.simulation(0).field_y_mm, du)
    points, images = [], {}
    for key, ch in chans.items():
        pt = _point(cfg, key, ch, truth, geo, ds["dose_mean_mGy"], keep_images and key[2] == cfg.counts[-1])
        if pt.images:
            images[key[0], key[1]] = pt.images["rsp"]
        points.append({k: v for k, v in pt.__dict__.items() if k != "images"})
    out = {"seed": ct.seed, "subset_seed": cfg.seed, "protons": ct.n_protons, "angles": ct.n_angles,
           "pixel_mm": du, "phantom": ct.phantom.name, "energy_MeV": ct.energy_MeV, "physics": ct.physics, "hull": ct.hull,
           "scanner": None if ct.scanner is None else ct.scanner.name, "methods": list(cfg.methods),
           "policies": list(cfg.policies), "counts": list(cfg.counts), "smoothing_mm": list(cfg.smoothing_mm),
           "noise_roi_mm": cfg.noise_roi_mm, "edge_material": cfg.edge_material, "protons_exited": geo["n_exited"],
           "dose_mean_mGy": ds["dose_mean_mGy"], "dose_center_mGy": ds["dose_center_mGy"],
           "rsp_reference_energy_MeV": e_ref, "points": points,
           "wall_time_s": round(time.perf_counter() - t0, 3)}  # fmt: skip
    if keep_images:
        out["images"], out["rsp_true"] = images, truth
    return out
