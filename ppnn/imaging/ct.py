"""Proton CT slices along estimated paths: distance-driven binning, filtered back-projection, SART.

Acquisition: ``n_angles`` projections over 360 degrees; at each the object is rotated
by ``2 pi k / n_angles`` about its axis (:mod:`ppnn.sim.voxel_transport`) and a
parallel field of protons crosses it (ideal scanner, or ``CTConfig.scanner``: the paths,
WEPL and cuts then use its measurement).  Per proton: WEPL
(:func:`ppnn.imaging.wepl.wepl_mm`) and its estimated path at planes 1 mm apart.

Cuts and weights: per projection and detector bin (the path's position at the rotation
centre's depth), the selection or weighting policy ``CTConfig.policy``
(:mod:`ppnn.imaging.policies`; default: robust 3-sigma cuts on WEPL and the exit-angle
changes, :mod:`ppnn.imaging.binning`).

Distance-driven binning (Rit et al., Med. Phys. 40 (2013) 031103): for every depth
plane ``t_d`` of the beam frame, the mean WEPL of the protons whose path crosses
``(u, t_d)`` in each lateral bin ``u`` (weighted by the policy's per-proton weights) gives
one projection per depth ``S_k(t_d, u)``.

Reconstruction of ``RSP - RSP_background`` (the background - the water around the
object - fills the beam's 200 mm slab at every angle, so ``WEPL - RSP_b L`` is the line
integral of a compactly supported object):

* ``fbp`` (distance-driven FBP, Rit et al. 2013): each depth row is ramp-filtered
  along u; a pixel at beam-frame ``(u, t)`` takes, at each angle, the filtered
  projection of its own depth ``t`` (bilinear in (t, u)); the interpolation is
  scikit-image's :func:`skimage.transform.warp`, summed over angles (``pi / n_angles``);
* ``fbp-central``: scikit-image's :func:`skimage.transform.iradon` on the sinogram
  binned where the paths cross the plane through the rotation axis;
* ``sart``: scikit-image's :func:`skimage.transform.iradon_sart` (straight rays) on
  the same central sinogram, ``sart_iterations`` passes.

The ground truth is the rasterised phantom's RSP averaged over each pixel
(:func:`ppnn.imaging.wepl.true_rsp_map`) at the reference energy of
:func:`ppnn.imaging.wepl.reference_energy_MeV`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import h5py
import numpy as np
from skimage.transform import iradon, iradon_sart
from tqdm import tqdm

from ppnn import __version__
from ppnn.core.progress import Progress
from ppnn.core.errors import PPNNError, PhysicsConfigError
from ppnn.core.jsonable import to_jsonable
from ppnn.imaging.distance_driven import FILTERS, bin_along_paths, dd_backproject, mean_projection, ramp_filter
from ppnn.imaging.h5file import read_result_h5, write_result_h5
from ppnn.imaging.hull import HullPaths, check_hull_method, check_hull_mode, check_in_air, hull_paths_for
from ppnn.imaging.path_models import TRUE_PATH, PathModel, block_inputs, path_model
from ppnn.imaging.policies import policy_for_sigma, policy_info
from ppnn.imaging.prior import wepl_through_image
from ppnn.imaging.wepl import reference_energy_MeV, rsp_of_material, true_rsp_map, wepl_mm
from ppnn.sim.dose import DoseTally, slice_dose
from ppnn.sim.scanner import Scanner, entry_energy_MeV, load_scanner
from ppnn.sim.voxel_phantom import VoxelPhantom, load_phantom
from ppnn.sim.voxel_transport import VoxelSimulationConfig, VoxelTables, iterate_voxel, voxel_tables

__all__ = ["ALGORITHMS", "CTConfig", "CTSlice", "central_reconstructions", "CTSetup", "ct_setup", "CTAngle",
           "ct_angle", "CTReduction", "make_ct", "make_ct_multi", "write_ct", "read_ct", "CT_FORMAT", "angle_seed"]

CT_FORMAT = "ppnn-ct"
ALGORITHMS: tuple[str, ...] = ("fbp", "fbp-central", "sart")


def angle_seed(seed: int, k: int) -> int:
    """Seed of projection ``k``: ``seed * 2^20 + k`` (independent streams per projection)."""
    return (int(seed) << 20) + int(k)


@dataclass(frozen=True)
class CTConfig:
    """A CT scan and its reconstruction.

    Parameters
    ----------
    phantom : str or VoxelPhantom
        Shipped name, TOML/JSON path or phantom (default the CTP404-like one).
    method : str
        ``"true"`` or a registered estimator.
    n_protons : int
        Primaries over all projections.
    n_angles : int >= 2
        Projections over 360 degrees.
    seed : int
    energy_MeV, physics
    pixel_mm : float
        Detector bin and image pixel, mm.
    field_half_mm : float
        The field (and the reconstructed square) spans +-field_half_mm around the axis, mm.
    plane_mm : float
        Depth spacing of the distance-driven planes, mm (PPNN: its model's 1 mm planes).
    n_sigma : float
        Cut width (robust sigmas; 0: none); with ``policy`` given, replaced by that policy's cut width.
    filter_name : {"ramp", "shepp-logan", "cosine", "hann"}
    sart_iterations : int >= 1
    model : str or None
    chunk_size : int
    scanner : str, Scanner or None
        A scanner (shipped name, TOML/JSON path or :class:`~ppnn.sim.scanner.Scanner`) around
        the phantom: the paths, WEPL and cuts then use what it measures.  None or ``"ideal"``:
        the ideal scanner (stored as None: the same scan bit for bit).
    policy : str or None
        Selection or weighting policy (:data:`ppnn.imaging.policies.POLICIES`, or ``sigma-K``);
        None: the one of ``n_sigma`` (0 -> ``none``, 3 -> ``sigma-3``, K -> ``sigma-K``).
        An unknown name -> :class:`PhysicsConfigError` naming the known policies.
    hull : {"none", "known", "carve"}
        ``none``: every path runs over the whole box (planes 0..thickness); ``known``: the phantom's
        hull (:mod:`ppnn.imaging.hull`: straight lines in air, the estimator between the hull
        points); ``carve``: the hull carved from the scan's own projections (a first pass over
        them: :func:`ppnn.imaging.hull.carve_hull`); for a phantom in air and the methods of :data:`ppnn.imaging.hull.HULL_METHODS`
        (the PPNN family is refused); recorded in the config and the metadata (``hull``,
        ``protons_missing_hull``) when not ``none`` (``none``: the same output as without the field).
    """

    phantom: str | VoxelPhantom = "ctp404"
    method: str = "mlp"
    n_protons: int = 1_000_000
    n_angles: int = 180
    seed: int = 1
    energy_MeV: float = 200.0
    physics: Literal["em", "full"] = "full"
    pixel_mm: float = 1.0
    field_half_mm: float = 80.0
    plane_mm: float = 1.0
    n_sigma: float = 3.0
    filter_name: str = "shepp-logan"
    sart_iterations: int = 8
    model: str | None = None
    chunk_size: int = 100_000
    scanner: str | Scanner | None = None
    policy: str | None = None
    hull: str = "none"

    def __post_init__(self) -> None:
        ph = self.phantom if isinstance(self.phantom, VoxelPhantom) else load_phantom(self.phantom)
        object.__setattr__(self, "phantom", ph)
        sc = None if self.scanner is None else load_scanner(self.scanner)
        object.__setattr__(self, "scanner", None if sc is None or sc.is_ideal else sc)
        if check_hull_mode(self.hull) != "none":
            check_hull_method(self.method)
            check_in_air(ph)
        if isinstance(self.n_angles, bool) or not isinstance(self.n_angles, int) or self.n_angles < 2:
            raise PhysicsConfigError(f"n_angles must be an int >= 2, got {self.n_angles!r}")
        if self.n_protons < self.n_angles:
            raise PhysicsConfigError(f"n_protons ({self.n_protons}) must be at least n_angles ({self.n_angles})")
        for name in ("pixel_mm", "field_half_mm", "plane_mm"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise PhysicsConfigError(f"{name} must be > 0 mm, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if self.field_half_mm < 2 * self.pixel_mm:
            raise PhysicsConfigError("field_half_mm must cover at least two pixels")
        if self.filter_name not in FILTERS:
            raise PhysicsConfigError(f"filter_name must be one of {', '.join(FILTERS)}, got {self.filter_name!r}")
        if not isinstance(self.sart_iterations, int) or self.sart_iterations < 1:
            raise PhysicsConfigError(f"sart_iterations must be an int >= 1, got {self.sart_iterations!r}")
        if not (math.isfinite(float(self.n_sigma)) and self.n_sigma >= 0):
            raise PhysicsConfigError(f"n_sigma must be >= 0, got {self.n_sigma!r}")
        if self.policy is None:
            object.__setattr__(self, "policy", policy_for_sigma(self.n_sigma))
        else:
            try:
                info = policy_info(self.policy)
            except PPNNError as e:
                raise PhysicsConfigError(str(e)) from None
            if float(self.n_sigma) != info.n_sigma:
                object.__setattr__(self, "n_sigma", info.n_sigma)
        self.simulation(0)

    @property
    def n_u(self) -> int:
        """Detector bins (odd: bin (n_u - 1)/2 is centred on the axis)."""
        return 2 * int(round(self.field_half_mm / self.pixel_mm)) + 1

    @property
    def u_centres_mm(self) -> np.ndarray:
        """(n_u,) detector-bin centres (beam-frame x), mm."""
        return (np.arange(self.n_u) - (self.n_u - 1) / 2) * self.pixel_mm

    @property
    def angles_rad(self) -> np.ndarray:
        """(n_angles,) projection angles over 360 degrees, rad."""
        return 2 * np.pi * np.arange(self.n_angles) / self.n_angles

    def protons_at(self, k: int) -> int:
        """Primaries of projection ``k`` (the total shared out, the first ones one more)."""
        q, r = divmod(self.n_protons, self.n_angles)
        return q + (1 if k < r else 0)

    def simulation(self, k: int, *, mc_planes: bool | None = None) -> VoxelSimulationConfig:
        """The transport of projection ``k`` (``mc_planes``, default for method "true": the Monte Carlo
        scores the depth planes, which the true path needs)."""
        mc = self.method == TRUE_PATH if mc_planes is None else mc_planes
        ph = self.phantom
        cx = ph.rotation_center_mm[0]
        half = (self.n_u / 2) * self.pixel_mm
        return VoxelSimulationConfig(
            ph, self.energy_MeV, self.physics, max(1, self.protons_at(k)), angle_seed(self.seed, k),
            angle_rad=float(self.angles_rad[k]), beam="field", field_x_mm=(cx - half, cx + half), field_y_mm=(0.0, 0.0),
            plane_spacing_mm=self.plane_mm if mc else ph.thickness_mm,
            chunk_size=self.chunk_size, scanner=self.scanner)  # fmt: skip

    def to_json_dict(self) -> dict:
        """JSON-able description (``scanner`` only when there is one)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["phantom"] = self.phantom.to_json_dict()
        if self.hull == "none":
            d.pop("hull")
        if self.scanner is None:
            d.pop("scanner")
        else:
            d["scanner"] = self.scanner.to_json_dict()
        return d


@dataclass(frozen=True)
class CTSlice:
    """A reconstructed slice (object frame, rows = z, columns = x).

    Attributes
    ----------
    rsp, rsp_true : (n, n)
        Reconstruction of the chosen algorithm (distance-driven FBP) and the truth
        (``rsp_true`` None for a track set without a phantom map: not written).
    extra : dict of (n, n) arrays
        ``rsp_fbp_central``, ``rsp_sart``.
    sinogram_central : (n_u, n_angles)
        Mean WEPL minus the background's, binned at the plane through the axis, mm.
    x_centres_mm, z_centres_mm : (n,)
    pixel_mm : float
    meta : dict
    dose_mGy : (n, n) or None
        Dose of the scan (all angles) on the image pixels, mGy (:func:`ppnn.sim.dose.slice_dose`: the
        slice stands for a slab ``pixel_mm`` high, over which the protons spread uniformly in y); its
        mean over the non-air pixels and its centre pixel are ``meta["dose_mean_mGy"]`` and
        ``meta["dose_center_mGy"]``.  None: no dose scored (a scan from a track set).
    """

    rsp: np.ndarray
    rsp_true: np.ndarray | None
    extra: dict
    sinogram_central: np.ndarray
    x_centres_mm: np.ndarray
    z_centres_mm: np.ndarray
    pixel_mm: float
    meta: dict = field(default_factory=dict)
    dose_mGy: np.ndarray | None = None


def central_reconstructions(sino: np.ndarray, theta_deg: np.ndarray, pixel_mm: float, filter_name: str,
                            sart_iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """scikit-image's FBP (:func:`~skimage.transform.iradon`) and SART (``sart_iterations`` passes of
    :func:`~skimage.transform.iradon_sart`) of the central sinogram ``sino`` (n_u, n_angles), mm;
    returns (fbp, sart) of ``RSP - background`` (n_u, n_u)."""
    # scikit-image works in pixel units: line integrals / pixel size
    fbp_c = iradon(sino / pixel_mm, theta=theta_deg, filter_name=filter_name, circle=True)
    sart = None
    for _ in range(sart_iterations):
        sart = iradon_sart(sino / pixel_mm, theta=theta_deg, image=sart)
    return fbp_c, sart


@dataclass(frozen=True, eq=False)
class CTSetup:
    """What every projection of one scan shares (:func:`ct_setup`).

    ``paths``: the path model of each method (in order); ``d_c``: per method, its plane nearest the
    rotation axis (the central sinogram's and the cuts' plane); ``mc_planes``: the Monte Carlo scores
    the depth planes (method ``true``); ``e_in``: the scanner's entry energy (MeV) or None (ideal);
    ``background_rsp``; ``u0_mm``: the first detector bin's lower edge; ``x_mm``, ``z_mm`` (n_u,): the
    image's pixel centres, mm; ``hull_paths``: per method its paths on the hull (None: ``hull`` none);
    ``priors``: per method the first-pass image of a policy that needs one (None: no prior).
    """

    config: CTConfig
    paths: dict[str, PathModel]
    d_c: dict[str, int]
    mc_planes: bool
    e_in: float | None
    background_rsp: float
    u0_mm: float
    x_mm: np.ndarray
    z_mm: np.ndarray
    hull_paths: dict[str, HullPaths] | None = None
    priors: dict[str, np.ndarray] | None = None


def ct_setup(config: CTConfig, methods: list[str], paths: dict[str, PathModel] | None = None) -> CTSetup:
    """The :class:`CTSetup` of ``config`` for ``methods`` (``paths``: given path models by method); no method
    or planes not equally spaced -> :class:`PPNNError`."""
    ph = config.phantom
    L = ph.thickness_mm
    cx, cz = ph.rotation_center_mm
    planes = np.linspace(0.0, L, int(round(L / config.plane_mm)) + 1)
    if not methods:
        raise PPNNError("make_ct_multi: no method given")
    pms: dict[str, PathModel] = {}
    d_c: dict[str, int] = {}
    for m in dict.fromkeys(methods):
        pm = (paths or {}).get(m) or path_model(m, planes, energy_MeV=config.energy_MeV, thickness_mm=L,
                                                physics=config.physics, model=config.model, scanner=config.scanner,
                                                in_air=config.hull != "none")
        t = pm.z_mm
        if not np.allclose(np.diff(t), t[1] - t[0]):
            raise PPNNError(f"method {pm.method}: its planes are not equally spaced")
        pms[m], d_c[m] = pm, int(np.argmin(np.abs(t - cz)))
    needs_var = policy_info(config.policy).needs_variance
    no_sigma = [m for m, pm in pms.items() if needs_var and not pm.predicts_sigma]
    if no_sigma:
        raise PPNNError(f"policy {config.policy} needs a path that predicts its own sigma (ppnn-plus), not "
                        f"{', '.join(no_sigma)}")
    e_in = None if config.scanner is None else entry_energy_MeV(config.scanner, config.energy_MeV)
    u_c = config.u_centres_mm
    return CTSetup(config, pms, d_c, TRUE_PATH in pms, e_in, rsp_of_material(ph.background, reference_energy_MeV(
        config.energy_MeV, L)), float(u_c[0] - 0.5 * config.pixel_mm), cx + u_c, cz + u_c)


@dataclass(frozen=True, eq=False)
class CTAngle:
    """Projection ``k``'s share of a scan (:func:`ct_angle`), per method: ``sino`` (n_u,) its column of the
    central sinogram (mm), ``image`` (n_u, n_u) its filtered back-projection (before the ``pi / n_angles``
    factor), ``kept`` its protons kept; ``n_exited`` the protons that reached the exit; ``seconds``: the
    simulation's and per method (paths, binning, back-projection) wall-clock times, s."""

    k: int
    n_exited: int
    sino: dict[str, np.ndarray]
    image: dict[str, np.ndarray]
    kept: dict[str, int]
    seconds: dict[str, tuple[float, ...]]


def _paths(setup: CTSetup, name: str, rows: dict, k: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Method ``name``'s (m, P) path positions of a block, with the predicted variances (m,) and the prior's
    expected WEPLs (m,) where the policy needs them (else None)."""
    config, pm = setup.config, setup.paths[name]
    angle = float(config.angles_rad[k])
    var = None
    if setup.hull_paths is not None and policy_info(config.policy).needs_variance:
        xs, var = setup.hull_paths[name].positions_and_variance(rows, angle)
    elif setup.hull_paths is not None:
        xs = setup.hull_paths[name].positions(rows, angle)[0]
    elif policy_info(config.policy).needs_variance:
        xs, var = pm.positions_and_variance(rows, "x")
    else:
        xs = pm.positions(rows, "x")
    expected = None if setup.priors is None else wepl_through_image(
        xs, pm.z_mm, setup.priors[name], setup.x_mm, setup.z_mm, angle, config.phantom.rotation_center_mm,
        setup.background_rsp)  # fmt: skip
    return xs, var, expected


def ct_angle(setup: CTSetup, k: int, tables: VoxelTables, dose: DoseTally) -> CTAngle:
    """Simulate projection ``k`` (its own seeded run, deposits added to ``dose``), bin each method's paths
    (cuts per detector bin over all the projection's protons) and back-project; see the module docstring."""
    config = setup.config
    sim = config.simulation(k, mc_planes=setup.mc_planes)
    n_u, du, u_c = config.n_u, config.pixel_mm, config.u_centres_mm
    sums = {m: (np.zeros((pm.z_mm.size, n_u)), np.zeros((pm.z_mm.size, n_u))) for m, pm in setup.paths.items()}
    kept = dict.fromkeys(setup.paths, 0)
    times = {m: [0.0, 0.0, 0.0] for m in setup.paths}  # paths, binning, back-projection
    n_exit, t_sim = 0, 0.0
    t1 = time.perf_counter()
    for rows, _n in iterate_voxel(sim, tables=tables, dose=dose):
        t_sim += time.perf_counter() - t1
        m = rows["energy_out_MeV"].size
        n_exit += m
        if m == 0:
            t1 = time.perf_counter()
            continue
        f = block_inputs(rows, config.scanner, setup.e_in)  # what the scanner measured (ideal: the truth)
        w = wepl_mm(f["energy_in_MeV"], f["energy_out_MeV"])
        cuts = [w, f["theta_out_rad"] - f["theta_in_rad"], f["phi_out_rad"] - f["phi_in_rad"]]
        for name, pm in setup.paths.items():
            t2 = time.perf_counter()
            xs, var, expected = _paths(setup, name, rows, k)
            t3 = time.perf_counter()
            kept[name] += bin_along_paths(xs, w, cuts, setup.d_c[name], setup.u0_mm, du, config.n_sigma,
                                          *sums[name], policy=config.policy, nuclear=rows.get("nuclear"),
                                          variance_mm2=var, expected_wepl_mm=expected)
            times[name][0] += t3 - t2
            times[name][1] += time.perf_counter() - t3
        t1 = time.perf_counter()
    t_sim += time.perf_counter() - t1
    sino, image = {}, {}
    L = config.phantom.thickness_mm
    for name, pm in setup.paths.items():
        t2 = time.perf_counter()
        q = mean_projection(*sums[name], setup.background_rsp * L)
        sino[name] = q[setup.d_c[name]]
        image[name] = dd_backproject(ramp_filter(q, du, config.filter_name), pm.z_mm, u_c, float(config.angles_rad[k]),
                                     setup.x_mm, setup.z_mm, config.phantom.rotation_center_mm)
        times[name][2] += time.perf_counter() - t2
    return CTAngle(k, n_exit, sino, image, kept, {"simulation": (t_sim,), **{m: tuple(v) for m, v in times.items()}})


class CTReduction:
    """The projections' shares (:class:`CTAngle`) summed in angle order, whatever order they arrive in.

    :meth:`add` keeps a share that comes early until every lower angle is in, so the image is the
    same float64 sum ``((0 + B_0) + B_1) + ...`` for one process and for any cluster; an angle given
    twice or outside ``[0, n_angles)`` -> :class:`PPNNError`.  :meth:`finish` gives the slices.
    """

    def __init__(self, setup: CTSetup) -> None:
        n, na = setup.config.n_u, setup.config.n_angles
        self.setup = setup
        self.image = {m: np.zeros((n, n)) for m in setup.paths}
        self.sino = {m: np.zeros((n, na)) for m in setup.paths}
        self.kept = dict.fromkeys(setup.paths, 0)
        self.seconds = {m: np.zeros(3) for m in setup.paths}
        self.n_exited, self.simulation_s, self.next = 0, 0.0, 0
        self.waiting: dict[int, CTAngle] = {}

    def add(self, a: CTAngle) -> None:
        """Take projection ``a.k``'s share (added now if every lower angle is in, else kept until then)."""
        if not 0 <= a.k < self.setup.config.n_angles or a.k < self.next or a.k in self.waiting:
            raise PPNNError(f"CT reduction: projection {a.k} given twice or outside [0, {self.setup.config.n_angles})")
        self.waiting[a.k] = a
        while self.next in self.waiting:
            a = self.waiting.pop(self.next)
            for m in self.image:
                self.sino[m][:, a.k] = a.sino[m]
                self.image[m] += a.image[m]
                self.kept[m] += a.kept[m]
                self.seconds[m] += a.seconds[m]
            self.n_exited += a.n_exited
            self.simulation_s += a.seconds["simulation"][0]
            self.next += 1

    def finish(self, dose: DoseTally, t0: float) -> dict[str, CTSlice]:
        """The slice of each method (truth on ``dose.grid``; ``t0``: the run's start, ``time.perf_counter``);
        projections missing -> :class:`PPNNError`."""
        config, s = self.setup.config, self.setup
        if self.next != config.n_angles:
            raise PPNNError(f"CT reduction: {config.n_angles - self.next} of {config.n_angles} projections missing")
        L, du, b = config.phantom.thickness_mm, config.pixel_mm, s.background_rsp
        cx, cz = config.phantom.rotation_center_mm
        edges = (np.arange(config.n_u + 1) - config.n_u / 2) * du
        e_ref = reference_energy_MeV(config.energy_MeV, L)
        truth = true_rsp_map(dose.grid, cx + edges, cz + edges, energy_MeV=e_ref)
        ds = slice_dose(dose, cx + edges, cz + edges, config.simulation(0).field_y_mm, du)
        theta = np.degrees(config.angles_rad)
        out = {}
        for name, pm in s.paths.items():
            hull = None if s.hull_paths is None else s.hull_paths[name]
            if hull is not None:
                hull.check_crossed()
            t1 = time.perf_counter()
            fbp_c, sart = central_reconstructions(self.sino[name], theta, du, config.filter_name, config.sart_iterations)
            t_lib = time.perf_counter() - t1
            t_paths, t_bin, t_bp = (float(v) for v in self.seconds[name])
            meta = {
                "format": CT_FORMAT, "config": to_jsonable(dataclasses.replace(config, method=name).to_json_dict()),
                "estimator": to_jsonable(pm.metadata()), "seed": config.seed, "angle_seeds": "seed * 2^20 + k",
                "protons_simulated": config.n_protons, "protons_exited": self.n_exited, "protons_kept": self.kept[name],
                "policy": config.policy, "rsp_reference_energy_MeV": e_ref, "background_rsp": b,
                "algorithm": "fbp (distance-driven, Rit et al. 2013)", "methods_in_run": list(s.paths),
                "wall_time_s": round(time.perf_counter() - t0, 3), "simulation_time_s": round(self.simulation_s, 3),
                "path_time_s": round(t_paths, 3), "binning_time_s": round(t_bin, 3),
                "backprojection_time_s": round(t_bp, 3), "library_reconstruction_time_s": round(t_lib, 3),
                "single_method_time_s": round(self.simulation_s + t_paths + t_bin + t_bp + t_lib, 3),
                "software_version": __version__, "dose_mean_mGy": ds["dose_mean_mGy"],
                "dose_center_mGy": ds["dose_center_mGy"], **({} if hull is None else hull.metadata()),
            }  # fmt: skip
            out[name] = CTSlice(self.image[name] * (np.pi / config.n_angles) + b, truth,
                                {"rsp_fbp_central": fbp_c + b, "rsp_sart": sart + b}, self.sino[name], s.x_mm, s.z_mm,
                                du, meta, ds["dose_mGy"])
        return out


def make_ct(config: CTConfig, *, progress: Progress = False, paths: PathModel | None = None) -> CTSlice:
    """Simulate the scan, bin along ``config.method``'s paths, reconstruct (see the module docstring)."""
    return make_ct_multi(config, [config.method], progress=progress,
                         paths=None if paths is None else {config.method: paths})[config.method]


def make_ct_multi(config: CTConfig, methods: list[str], *, progress: Progress = False,
                  paths: dict[str, PathModel] | None = None) -> dict[str, CTSlice]:
    """One simulated scan reconstructed along the paths of each of ``methods`` (same protons, same cuts
    per method's own central bins); ``config.method`` is ignored.  Times per method in each ``meta``.
    Each projection is :func:`ct_angle`, summed by :class:`CTReduction` (as the Dask job,
    :mod:`ppnn.distributed.ct_job`, does: the same bytes)."""
    t0 = time.perf_counter()
    setup = ct_setup(config, methods, paths)
    tables = voxel_tables(config.simulation(0, mc_planes=setup.mc_planes))
    if config.hull != "none":
        setup = dataclasses.replace(setup, hull_paths=hull_paths_for(config, setup.paths, tables, setup.mc_planes))
    if policy_info(config.policy).needs_prior:  # the first pass: the same scan with 3-sigma cuts
        first = make_ct_multi(dataclasses.replace(config, policy="sigma-3"), list(setup.paths), paths=setup.paths)
        setup = dataclasses.replace(setup, priors={m: first[m].rsp for m in setup.paths})
    dose = DoseTally(tables.grid)  # every angle's deposits, object frame
    red = CTReduction(setup)
    bar = None
    if progress is True:
        bar = tqdm(total=config.n_angles, unit="proj", desc=f"ct {','.join(setup.paths)}", leave=False)
    for k in range(config.n_angles):
        red.add(ct_angle(setup, k, tables, dose))
        if bar is not None:
            bar.update(1)
        elif callable(progress):
            progress(k + 1, config.n_angles)
    if bar is not None:
        bar.close()
    return red.finish(dose, t0)


def write_ct(path: str | os.PathLike, ct: CTSlice) -> Path:
    """Write ``ct`` to HDF5 (atomic): ``rsp``, ``rsp_true`` (when known; else the attribute ``truth`` says
    why not), the extra reconstructions, the central sinogram; with a dose, ``dose_mGy`` and the
    attributes ``dose_mean_mGy``, ``dose_center_mGy``; with a hull, the attribute ``hull`` (its mode:
    ``known``; absent: none)."""
    attrs = {"pixel_mm": ct.pixel_mm, "voxel_mm": [ct.pixel_mm, ct.pixel_mm]}
    if "hull" in ct.meta:
        attrs["hull"] = str(ct.meta["hull"]["mode"])
    if ct.rsp_true is None:
        attrs["truth"] = str(ct.meta.get("truth", "none: no phantom map (rsp_true not written)"))
    truth = () if ct.rsp_true is None else (("rsp_true", ct.rsp_true, "1"),)
    dose = ()
    if ct.dose_mGy is not None:
        attrs.update({k: float(ct.meta[k]) for k in ("dose_mean_mGy", "dose_center_mGy")})
        dose = (("dose_mGy", ct.dose_mGy, "mGy"),)
    return write_result_h5(
        path, CT_FORMAT, attrs, ct.meta,
        (("rsp", ct.rsp, "1"), *truth, *((k, v, "1") for k, v in ct.extra.items()),
         ("sinogram_central_mm", ct.sinogram_central, "mm"),
         ("x_centres_mm", ct.x_centres_mm, "mm"), ("z_centres_mm", ct.z_centres_mm, "mm"), *dose),
    )


def _read_ct(f: h5py.File) -> CTSlice:
    extra = {k: f[k][()] for k in ("rsp_fbp_central", "rsp_sart") if k in f}
    return CTSlice(f["rsp"][()], f["rsp_true"][()] if "rsp_true" in f else None, extra, f["sinogram_central_mm"][()],
                   f["x_centres_mm"][()], f["z_centres_mm"][()], float(f.attrs["pixel_mm"]),
                   json.loads(f.attrs["meta"]), f["dose_mGy"][()] if "dose_mGy" in f else None)


def read_ct(path: str | os.PathLike) -> CTSlice:
    """Read a file of :func:`write_ct`; a wrong file -> :class:`PPNNError` naming it."""
    return read_result_h5(path, CT_FORMAT, "CT slice", _read_ct)
