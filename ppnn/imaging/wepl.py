"""Water-equivalent path length (WEPL) per proton, relative stopping power (RSP) and ground-truth maps.

WEPL of a proton that entered with ``E_in`` and left with ``E_out``:
``WEPL = R_w(E_in) - R_w(E_out)``, the difference of CSDA ranges in water
(:func:`ppnn.physics.stopping.range_table` of ``G4_WATER``, I = 78 eV: the water of
the simulator, so that a water phantom of thickness L gives WEPL = L on average).
With I = 75 eV the same table reproduces NIST PSTAR's WEPL ``R(200 MeV) - R(E_out)``
within 0.1 % for every exit energy from 3 to 175 MeV (:func:`pstar_wepl_deviation`) and
its CSDA ranges within 0.4 % from 30 to 300 MeV (:func:`pstar_range_deviation`), tested.

RSP of a material: ``S_mat(E) / S_water(E)`` at a reference energy
(:func:`reference_energy_MeV`: the CSDA energy of the beam at the phantom's
mid-depth in water, about 150 MeV for 200 MeV and 200 mm).  The RSP depends on
energy by up to 0.45 % (cortical bone) and 1 % (aluminium) between 80 and 200 MeV;
the reference energy is the one of the phantom's centre, where the inserts lie.

Ground truth of a radiograph: the line integral of the voxel grid's RSP along the
beam (z from 0 to the exit) through each pixel, averaged over the pixel
(:func:`true_wepl_map`); of a CT slice: the RSP averaged over each pixel of the
reconstruction grid (:func:`true_rsp_map`).  Both use the *rasterised* phantom, which
is what the transport sees.
"""

from __future__ import annotations

import math

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import get_material
from ppnn.physics.stopping import csda_energy_after_MeV, load_pstar_water, range_table, stopping_power_MeV_per_mm
from ppnn.sim.voxel_phantom import VoxelGrid, beam_to_object

__all__ = [
    "WATER",
    "wepl_mm",
    "energy_out_for_wepl_MeV",
    "pstar_range_deviation",
    "pstar_wepl_deviation",
    "reference_energy_MeV",
    "rsp_of_material",
    "rsp_of_grid",
    "true_wepl_map",
    "true_rsp_map",
]

#: the simulator's water (I = 78 eV, Geant4 G4_WATER)
WATER = "G4_WATER"


def wepl_mm(energy_in_MeV: np.ndarray | float, energy_out_MeV: np.ndarray | float) -> np.ndarray:
    """WEPL (mm) from entry and exit kinetic energies (MeV): ``R_w(E_in) - R_w(E_out)``.

    Any broadcastable shapes; exit energies <= 0 give the full range ``R_w(E_in)``.
    """
    tab = range_table(get_material(WATER))
    e_in = np.asarray(energy_in_MeV, dtype=np.float64)
    e_out = np.asarray(energy_out_MeV, dtype=np.float64)
    r_out = np.where(e_out > 0, tab.range_at(np.maximum(e_out, 1e-3)), 0.0)
    return tab.range_at(e_in) - r_out


def energy_out_for_wepl_MeV(energy_in_MeV: float, wepl: np.ndarray | float) -> np.ndarray:
    """Inverse of :func:`wepl_mm`: exit energy (MeV) after ``wepl`` mm of water (CSDA)."""
    return csda_energy_after_MeV(energy_in_MeV, wepl, get_material(WATER))


def pstar_range_deviation(e_min_MeV: float = 30.0, e_max_MeV: float = 300.0) -> float:
    """Largest relative deviation of the project's CSDA range in water (I = 75 eV) from NIST PSTAR.

    Over the PSTAR energies in ``[e_min_MeV, e_max_MeV]`` (PSTAR: liquid water, I = 75 eV).
    0.39 % from 30 MeV up (0.03 % from 150 MeV); below 25 MeV the Bethe formula without
    shell corrections gives ranges up to 1.2 % short at 10 MeV (0.014 mm).
    """
    d = load_pstar_water()
    sel = (d[:, 0] >= e_min_MeV) & (d[:, 0] <= e_max_MeV)
    ours = range_table(get_material(WATER).with_I(75.0)).range_at(d[sel, 0])
    ref = d[sel, 2] * 10.0  # g/cm2 -> mm at 1 g/cm3
    return float(np.max(np.abs(ours / ref - 1.0)))


def pstar_wepl_deviation(energy_in_MeV: float = 200.0, e_min_MeV: float = 3.0) -> float:
    """Largest relative deviation of :func:`wepl_mm` (with I = 75 eV) from PSTAR's ``R(E_in) - R(E_out)``.

    Over the PSTAR exit energies ``e_min_MeV <= E_out < E_in`` (``E_in`` a PSTAR energy).
    """
    d = load_pstar_water()
    tab = range_table(get_material(WATER).with_I(75.0))
    i_in = int(np.argmin(np.abs(d[:, 0] - energy_in_MeV)))
    if abs(d[i_in, 0] - energy_in_MeV) > 1e-9:
        raise PhysicsConfigError(f"pstar_wepl_deviation: {energy_in_MeV:g} MeV is not a PSTAR energy")
    sel = (d[:, 0] >= e_min_MeV) & (d[:, 0] < energy_in_MeV)
    ref = (d[i_in, 2] - d[sel, 2]) * 10.0
    ours = tab.range_at(d[i_in, 0]) - tab.range_at(d[sel, 0])
    return float(np.max(np.abs(ours / ref - 1.0)))


def reference_energy_MeV(beam_energy_MeV: float, thickness_mm: float) -> float:
    """CSDA energy (MeV) of the beam at half the phantom thickness in water: where RSPs are evaluated."""
    e = float(csda_energy_after_MeV(beam_energy_MeV, thickness_mm / 2.0, get_material(WATER)))
    if not e > 0:
        raise PhysicsConfigError(f"beam of {beam_energy_MeV:g} MeV stops before half of {thickness_mm:g} mm of water")
    return e


def rsp_of_material(name: str, energy_MeV: float) -> float:
    """Relative stopping power ``S_mat / S_water`` of material ``name`` at ``energy_MeV``."""
    m = get_material(name)
    return float(stopping_power_MeV_per_mm(energy_MeV, m) / stopping_power_MeV_per_mm(energy_MeV, get_material(WATER)))


def rsp_of_grid(grid: VoxelGrid, energy_MeV: float) -> np.ndarray:
    """(n_materials,) RSP of each of the grid's materials at ``energy_MeV``."""
    return np.array([rsp_of_material(n, energy_MeV) for n in grid.material_names])


def true_wepl_map(grid: VoxelGrid, x_edges_mm: np.ndarray, y_edges_mm: np.ndarray, *, energy_MeV: float,
                  thickness_mm: float, angle_rad: float = 0.0, supersample: int = 4,
                  dz_mm: float | None = None) -> np.ndarray:
    """(ny, nx) WEPL (mm) of straight beam-frame lines along z through each pixel, pixel-averaged.

    Parameters
    ----------
    grid : VoxelGrid
    x_edges_mm, y_edges_mm : (nx+1,), (ny+1,) pixel edges (beam frame), mm
    energy_MeV : reference energy of the RSPs (:func:`reference_energy_MeV`)
    thickness_mm : depth of the exit plane, mm
    angle_rad : rotation of the object (a CT projection); 0 for a radiograph
    supersample : lines per pixel along each axis
    dz_mm : integration step along z (default a quarter voxel)
    """
    rsp = rsp_of_grid(grid, energy_MeV)
    xe = np.asarray(x_edges_mm, dtype=np.float64)
    ye = np.asarray(y_edges_mm, dtype=np.float64)
    k = max(1, int(supersample))
    f = (np.arange(k) + 0.5) / k
    xs = (xe[:-1, None] + np.diff(xe)[:, None] * f).ravel()  # (nx k,)
    y_invariant = grid.shape[1] == 1
    ys = np.zeros(1) if y_invariant else (ye[:-1, None] + np.diff(ye)[:, None] * f).ravel()
    dz = (min(v for v in grid.voxel_mm if math.isfinite(v)) / 4) if dz_mm is None else float(dz_mm)
    nz = max(1, int(math.ceil(thickness_mm / dz)))
    zs = (np.arange(nz) + 0.5) * (thickness_mm / nz)
    out = np.zeros((ys.size, xs.size))
    for j, yv in enumerate(ys):  # rows of lines (one row for a 2-D phantom)
        X, Z = beam_to_object(xs[:, None], zs[None, :], angle_rad, grid.rotation_center_mm)
        m = grid.material_at(X, np.full_like(X, yv), Z)
        out[j] = rsp[m].sum(axis=1) * (thickness_mm / nz)
    wx = out.reshape(ys.size, xe.size - 1, k).mean(axis=2)
    if y_invariant:
        return np.repeat(wx, ye.size - 1, axis=0)
    return wx.reshape(ye.size - 1, k, xe.size - 1).mean(axis=1)


def true_rsp_map(grid: VoxelGrid, x_edges_mm: np.ndarray, z_edges_mm: np.ndarray, *, energy_MeV: float,
                 y_mm: float = 0.0, supersample: int = 4) -> np.ndarray:
    """(nz, nx) RSP averaged over each pixel of an object-frame slice at ``y_mm`` (a CT truth)."""
    rsp = rsp_of_grid(grid, energy_MeV)
    k = max(1, int(supersample))
    f = (np.arange(k) + 0.5) / k
    xe = np.asarray(x_edges_mm, dtype=np.float64)
    ze = np.asarray(z_edges_mm, dtype=np.float64)
    xs = (xe[:-1, None] + np.diff(xe)[:, None] * f).ravel()
    zs = (ze[:-1, None] + np.diff(ze)[:, None] * f).ravel()
    Z, X = np.meshgrid(zs, xs, indexing="ij")
    vals = rsp[grid.material_at(X, np.full_like(X, y_mm), Z)]
    return vals.reshape(ze.size - 1, k, xe.size - 1, k).mean(axis=(1, 3))
