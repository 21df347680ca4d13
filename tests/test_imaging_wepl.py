"""WEPL, RSP and ground-truth maps (ppnn.imaging.wepl) and the robust per-bin cuts (ppnn.imaging.binning)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ppnn.imaging.binning import MAD_TO_SIGMA, grouped_median, robust_bin_mean
from ppnn.imaging.wepl import (
    energy_out_for_wepl_MeV, pstar_range_deviation, pstar_wepl_deviation, reference_energy_MeV, rsp_of_material,
    true_rsp_map, true_wepl_map, wepl_mm,
)  # fmt: skip
from ppnn.sim.voxel_phantom import Box, VoxelPhantom, load_phantom, rasterise


def test_wepl_against_pstar() -> None:
    # NIST PSTAR (I = 75 eV): R(200 MeV) - R(E_out) for every tabulated exit energy, to 0.5 % (we get < 0.1 %)
    assert pstar_wepl_deviation(200.0) < 0.005
    assert pstar_wepl_deviation(250.0) < 0.005
    assert pstar_range_deviation(30.0, 300.0) < 0.005
    # PSTAR ranges 259.6 mm (200 MeV) and 77.18 mm (100 MeV): WEPL 182.4 mm with I = 75 eV; I = 78 eV is
    # about 0.5 % longer (REFERENCE.md): our water gives 182.4 * (1.003 .. 1.007)
    assert wepl_mm(200.0, 100.0) == pytest.approx(182.42 * 1.005, rel=0.003)


def test_wepl_inverse_and_edge_cases() -> None:
    w = np.array([10.0, 100.0, 200.0])
    np.testing.assert_allclose(wepl_mm(200.0, energy_out_for_wepl_MeV(200.0, w)), w, rtol=1e-6)
    assert wepl_mm(200.0, 0.0) == pytest.approx(wepl_mm(200.0, 1e-9), abs=0.01)  # stopped: the full range
    assert reference_energy_MeV(200.0, 200.0) == pytest.approx(151.3, abs=0.5)


def test_rsp_of_materials() -> None:
    assert rsp_of_material("G4_WATER", 150.0) == 1.0
    # Bethe with I = 110 eV, rho 1.92: RSP of ICRU 46 cortical bone about 1.70 (literature 1.69-1.71)
    assert rsp_of_material("G4_BONE_CORTICAL_ICRP", 150.0) == pytest.approx(1.705, abs=0.01)
    assert rsp_of_material("LUNG_INFLATED", 150.0) == pytest.approx(0.30 * rsp_of_material("G4_LUNG_ICRP", 150.0) / 1.04)


def test_true_wepl_of_an_aluminium_block() -> None:
    ph = VoxelPhantom("blk", 200.0, 0.5, "G4_WATER", (Box("G4_Al", (-10, 0, 100), (20, math.inf, 10)),),
                      x_range_mm=(-40, 40))  # fmt: skip
    g = rasterise(ph)
    xe = np.array([-15.0, -14.0, 4.0, 5.0])  # pixels inside, across nothing, outside
    w = true_wepl_map(g, xe, np.array([-1.0, 1.0]), energy_MeV=150.0, thickness_mm=200.0, supersample=72)
    r_al = rsp_of_material("G4_Al", 150.0)
    assert w.shape == (1, 3)
    assert w[0, 0] == pytest.approx(190.0 + 10.0 * r_al, rel=1e-6)
    assert w[0, 2] == pytest.approx(200.0, rel=1e-9)
    # the middle pixel x in [-14, 4] has 14 of its 18 mm behind the block (right face at x = 0)
    assert w[0, 1] == pytest.approx(200.0 + 10.0 * (r_al - 1) * 14 / 18, rel=1e-3)


def test_true_rsp_map_of_ctp404_inserts() -> None:
    ph = load_phantom("ctp404")
    g = rasterise(ph)
    ins = ph.labelled("insert:")[-1]  # cortical bone
    e = np.array([-1.0, 1.0])
    m = true_rsp_map(g, ins.center_mm[0] + e, ins.center_mm[2] + e, energy_MeV=150.0)
    assert m[0, 0] == pytest.approx(rsp_of_material(ins.material, 150.0), rel=1e-9)


def test_grouped_median_and_robust_cuts() -> None:
    rng = np.random.default_rng(3)
    idx = rng.integers(0, 5, 20_000)
    v = 200.0 + idx + rng.normal(0, 3.0, idx.size)
    tail = rng.random(idx.size) < 0.1
    v[tail] -= rng.exponential(40.0, tail.sum())  # a one-sided nuclear-like tail
    med = grouped_median(idx, v, 6)
    assert np.isnan(med[5])
    mean, cnt, std = robust_bin_mean(idx, v, 6, n_sigma=3.0)
    # the cut removes the tail: the mean comes back to the core within 0.25 mm (the part of the tail
    # inside 3 sigma stays: -0.1 to -0.2 mm here), the width to 3 mm
    np.testing.assert_allclose(mean[:5], 200.0 + np.arange(5), atol=0.25)
    assert np.all(np.abs(std[:5] - 3.0) < 0.3)
    raw = np.bincount(idx, weights=v, minlength=6)[:5] / np.bincount(idx, minlength=6)[:5]
    assert np.all(raw < 200.0 + np.arange(5) - 3.0)  # without cuts the tail pulls the mean down by ~4 mm
    assert MAD_TO_SIGMA == pytest.approx(1.4826, abs=1e-4)
    m0, c0, _ = robust_bin_mean(idx, v, 6, n_sigma=0.0)
    assert c0.sum() == idx.size
