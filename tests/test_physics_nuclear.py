"""Tests of the nuclear model (ppnn.physics.nuclear) against ICRU 63 / REFERENCE.md numbers,
independent formulas (Letaw 1983, Rutherford, two-body kinematics) and its own ICDFs."""

from __future__ import annotations

import math
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from numba import njit

from ppnn.physics import nuclear as N
from ppnn.physics import nuclear_params as P
from ppnn.core.constants import PROTON_MASS_MeV
from ppnn.core.errors import PhysicsConfigError

M_P = PROTON_MASS_MeV
WATER = SimpleNamespace(density_g_cm3=1.0, mass_fractions={"H": 0.111894, "O": 0.888106})
# ICRU 63 tables (not in the repository): beside the checkout as ../shared/physics/...
ICRU_DIR = Path(
    os.environ.get(
        "PPNN_ICRU63_DIR",
        Path(__file__).resolve().parents[2] / "shared" / "physics" / "icru63_oxygen",
    )
)


@pytest.fixture(scope="module")
def water_tables() -> N.NuclearTables:
    return N.build_nuclear_tables([WATER])


@pytest.fixture(scope="module")
def tables_200() -> N.NuclearTables:
    """Grid whose last node is exactly 200 MeV (sampling there uses one row)."""
    return N.build_nuclear_tables([WATER], n_energies=60, energy_min_MeV=2.0, energy_max_MeV=200.0)


# --- cross sections -------------------------------------------------------------------
@pytest.mark.parametrize("T, ref_mb", [(50, 401), (100, 297), (150, 295), (200, 295), (250, 295)])
def test_nonelastic_o_matches_icru63(T, ref_mb):
    # REFERENCE.md section 6, ICRU 63 column.
    assert N.nonelastic_cross_section_mb(T, "O") == pytest.approx(ref_mb, rel=0.02)


def _letaw_mb(A: float, E: float) -> float:
    """Letaw, Silberberg & Tsao (1983, ApJS 51, 271) proton-nucleus non-elastic sigma."""
    s_hi = 45.0 * A**0.7 * (1 + 0.016 * math.sin(5.3 - 2.63 * math.log(A)))
    return s_hi * (1 - 0.62 * math.exp(-E / 200.0) * math.sin(10.9 * E**-0.28))


@pytest.mark.parametrize("element", ["C", "N", "P", "Ca"])
def test_a23_scaling_close_to_letaw_ratios(element):
    A = N.ATOMIC_WEIGHT[element]
    ours = N.nonelastic_cross_section_mb(200.0, element) / N.nonelastic_cross_section_mb(200.0, "O")
    letaw = _letaw_mb(A, 200.0) / _letaw_mb(15.999, 200.0)
    assert ours == pytest.approx(letaw, rel=0.06)
    assert N.nonelastic_cross_section_mb(200.0, "H") == 0.0


def test_water_removal_rates_per_cm(water_tables):
    # REFERENCE.md: O non-elastic about 0.99 %/cm at 100-250 MeV, p-p about 0.16 %/cm at 200.
    t = water_tables
    for T in (100.0, 150.0, 200.0, 250.0):
        s = N.macro_per_mm(T, 0, t.energy_grid_MeV, t.macro_nonel_per_mm) * 10
        assert s == pytest.approx(0.0099, rel=0.03)
    s_pp = N.macro_per_mm(200.0, 0, t.energy_grid_MeV, t.macro_pp_per_mm) * 10
    assert s_pp == pytest.approx(0.0016, rel=0.05)
    # p-p elastic cross section per proton: about 23 mb at 200 MeV (PDG p-p data).
    assert N.pp_elastic_cross_section_mb(200.0) == pytest.approx(23.0, rel=0.05)


def test_o_elastic_sigma_above_5_degrees():
    # REFERENCE.md: 75.5 mb at 200 MeV, 82 mb at 250 MeV, 241 mb at 100 MeV (ICRU 63).
    s = N.o_elastic_cross_section_mb(np.array([100.0, 200.0, 250.0]))
    np.testing.assert_allclose(s, [241.0, 75.5, 82.0], rtol=0.01)


def test_o_elastic_angular_distribution_200MeV():
    # REFERENCE.md: 0.81, 0.33, 0.083, 0.0125 b/sr at 5, 10, 15, 20 deg (ICRU 63).
    th = np.deg2rad([5.0, 10.0, 15.0, 20.0])
    d = N.o_elastic_dsigma_domega_b_sr(200.0, th)
    np.testing.assert_allclose(d, [0.81, 0.33, 0.083, 0.0125], rtol=0.10)
    # sigma above 10 deg from the model equals the integral of its own density
    fine = np.deg2rad(np.linspace(10.0, 180.0, 20001))
    dens = N.o_elastic_dsigma_domega_b_sr(200.0, fine)
    integ = np.trapezoid(2 * np.pi * np.sin(fine) * dens, fine)
    assert N.o_elastic_cross_section_mb(200.0, math.radians(10.0)) == pytest.approx(
        integ * 1e3, rel=0.02
    )


def test_coulomb_subtraction_matches_rutherford_integral():
    # Small-angle point-charge Rutherford above theta0: sigma = 4 pi k^2 / theta0^2,
    # k = Z alpha hbar c / (p v) (lab, independent of the CM form used in the fit).
    for T in (100.0, 200.0):
        p = math.sqrt(T * (T + 2 * M_P))
        pv = p * p / (T + M_P)
        k_fm = 8 * 1.439964 / pv
        ruth_mb = 4 * math.pi * k_fm**2 / math.radians(5.0) ** 2 * 10.0  # fm^2 -> mb
        diff = N.o_elastic_cross_section_mb(T) - N.o_elastic_cross_section_mb(
            T, coulomb_subtracted=True
        )
        assert diff == pytest.approx(ruth_mb, rel=0.2)


def test_theta_min_below_data_is_an_error():
    with pytest.raises(PhysicsConfigError, match="5 degree"):
        N.o_elastic_cross_section_mb(200.0, math.radians(2.0))


# --- energy sharing ------------------------------------------------------------------
def _i(T: float) -> int:
    return int(np.flatnonzero(P.NONEL_ENERGY_MEV == T)[0])


def test_secondary_proton_energy_sharing_matches_reference():
    # REFERENCE.md: at 200 MeV protons carry about 47-50 % of T, multiplicity 2.17.
    i = _i(200.0)
    assert P.PROTON_MULTIPLICITY[i] == pytest.approx(2.17, abs=0.02)
    assert 0.46 <= P.PROTON_ENERGY_FRACTION[i] <= 0.51


@pytest.mark.parametrize("T", [100.0, 200.0])
def test_leading_proton_tables_reproduce_ddx_fast_part(tables_200, T):
    """Above T/2 at most one proton per event exists, so the leading proton's spectrum
    there must be the DDX's: P(eps > 1/2) and its energy moment are compared with the
    numbers integrated from the ICRU spectrum by the fit script."""
    t = N.build_nuclear_tables([WATER], n_energies=60, energy_min_MeV=T / 100, energy_max_MeV=T)
    row = t.nonel_eps_icdf[-1]
    u = np.linspace(0.0, 1.0, row.size)
    fine_u = np.linspace(0.0, 1.0, 200001)
    eps = np.interp(fine_u, u, row)
    p = t.nonel_p_prob[-1]
    i = _i(T)
    assert p * np.mean(eps > 0.5) == pytest.approx(P.FAST_PROTON_PROB[i], rel=0.03)
    assert p * np.mean(eps * (eps > 0.5)) == pytest.approx(
        P.FAST_PROTON_ENERGY_FRACTION[i], rel=0.03
    )
    # the leading proton carries less than all protons, more than the fast ones
    lead = p * eps.mean()
    assert P.FAST_PROTON_ENERGY_FRACTION[i] < lead < P.PROTON_ENERGY_FRACTION[i]


def test_removal_fractions_200mm_water():
    # REFERENCE.md (computed): 17.9 % O non-elastic, 20.8 % with p-p, 27.6 % with O elastic.
    assert N.removal_fraction_water(200.0, 200.0) == pytest.approx(0.179, abs=0.003)
    assert N.removal_fraction_water(processes=("nonel", "pp")) == pytest.approx(0.208, abs=0.003)
    full = N.removal_fraction_water(processes=("nonel", "pp", "el"))
    assert full == pytest.approx(0.276, abs=0.004)
    nuc = N.removal_fraction_water(processes=("nonel", "pp", "el"), coulomb_subtracted=True)
    assert 0.208 < nuc < full
    with pytest.raises(PhysicsConfigError, match="unknown"):
        N.removal_fraction_water(processes=("nonel", "bogus"))


def test_csda_range_water_matches_pstar():
    # PSTAR CSDA range of water at 200 MeV: 25.96 g/cm^2 (REFERENCE.md section 1).
    assert N.csda_energy_water(200.0, 259.6 * 0.99) > 0.0
    assert N.csda_energy_water(200.0, 259.6 * 1.01) == 0.0


# --- kinematics ----------------------------------------------------------------------
def test_pp_kinematics_invariants():
    rng = np.random.default_rng(3)
    for T in (10.0, 100.0, 200.0, 250.0):
        p = math.sqrt(T * (T + 2 * M_P))
        for c in rng.uniform(-1.0, 1.0, 200):
            T1, th1, T2, th2 = N.pp_elastic_kinematics(T, c)
            assert T1 + T2 == pytest.approx(T, rel=1e-12)
            assert 0.0 <= th1 <= math.pi / 2 + 1e-12 and 0.0 <= th2 <= math.pi / 2 + 1e-12
            if 1e-6 < T1 < T - 1e-6:
                assert math.tan(th1) * math.tan(th2) == pytest.approx(
                    2 * M_P / (T + 2 * M_P), rel=1e-9
                )
            p1 = math.sqrt(T1 * (T1 + 2 * M_P))
            p2 = math.sqrt(T2 * (T2 + 2 * M_P))
            assert p1 * math.cos(th1) + p2 * math.cos(th2) == pytest.approx(p, rel=1e-9)
            assert p1 * math.sin(th1) == pytest.approx(p2 * math.sin(th2), abs=1e-7 * p)


def test_pp_sampler_follows_the_faster_proton():
    T = 200.0
    th_sym = math.atan(math.sqrt(2 * M_P / (T + 2 * M_P)))  # 43.6 deg
    for u in np.linspace(0.0, 0.999, 50):
        T1, th1 = N.sample_pp_elastic(T, u)
        assert T / 2 <= T1 <= T
        assert th1 <= th_sym + 1e-12
    # isotropic in CM: T' uniform on [T/2, T], mean 3T/4
    rng = np.random.default_rng(5)
    Ts = np.array([N.sample_pp_elastic(T, u)[0] for u in rng.random(20000)])
    assert Ts.mean() == pytest.approx(0.75 * T, rel=0.005)


def test_elastic_recoil_conserves_four_momentum():
    m, M = M_P, 14895.08  # 16O nucleus
    for T in (20.0, 200.0):
        p = math.sqrt(T * (T + 2 * m))
        for th in np.deg2rad([1.0, 5.0, 20.0, 60.0, 150.0]):
            T1 = N.two_body_elastic_energy(T, th, m, M)
            p1 = math.sqrt(T1 * (T1 + 2 * m))
            # recoil momentum from momentum conservation, its energy from energy conservation
            q2 = p * p + p1 * p1 - 2 * p * p1 * math.cos(th)
            e_rec = T - T1
            assert math.sqrt(q2 + M * M) - M == pytest.approx(e_rec, rel=1e-7, abs=1e-9)
    # equal masses reproduce the p-p relation
    T1, th1, _, _ = N.pp_elastic_kinematics(200.0, 0.3)
    assert N.two_body_elastic_energy(200.0, th1, m, m) == pytest.approx(T1, rel=1e-9)


# --- tables and samplers -------------------------------------------------------------
def test_tables_shapes_and_sanity(water_tables):
    t = water_tables
    K = t.energy_grid_MeV.size
    assert t.energy_grid_MeV[0] == pytest.approx(1.0)
    assert t.energy_grid_MeV[-1] == pytest.approx(300.0)
    assert np.allclose(np.diff(np.log(t.energy_grid_MeV)), np.log(300.0) / (K - 1))
    for a in t:
        assert a.dtype == np.float64 and np.all(np.isfinite(a))
    for a in (t.macro_nonel_per_mm, t.macro_el_per_mm, t.macro_pp_per_mm):
        assert a.shape == (1, K)
    J = t.nonel_eps_edges.size - 1
    assert t.nonel_theta_icdf_rad.shape[:2] == (K, J)
    assert np.all((t.nonel_p_prob >= 0) & (t.nonel_p_prob <= 1))
    for icdf in (t.nonel_eps_icdf, t.el_theta_icdf_rad, t.nonel_theta_icdf_rad):
        assert np.all(np.diff(icdf, axis=-1) >= 0)
    assert np.all(t.el_theta_icdf_rad <= math.pi) and np.all(t.nonel_eps_icdf <= 1.0)
    # no nuclear interactions below 7 MeV
    low = t.energy_grid_MeV < 6.9
    assert np.all(t.macro_nonel_per_mm[:, low] == 0) and np.all(t.macro_el_per_mm[:, low] == 0)


def test_material_errors_and_vacuum():
    bad = SimpleNamespace(density_g_cm3=1.0, mass_fractions={"O": 0.5, "Xx": 0.5})
    with pytest.raises(PhysicsConfigError, match="element 'Xx'"):
        N.build_nuclear_tables([bad])
    neg = SimpleNamespace(density_g_cm3=-1.0, mass_fractions={"O": 1.0})
    with pytest.raises(PhysicsConfigError, match=r"materials\[0\].density_g_cm3"):
        N.build_nuclear_tables([neg])
    vac = SimpleNamespace(density_g_cm3=1e-25, mass_fractions={"H": 1.0})
    t = N.build_nuclear_tables([WATER, vac])
    assert np.all(t.macro_nonel_per_mm[1] == 0) and np.all(t.macro_el_per_mm[1] == 0)
    assert np.all(t.macro_pp_per_mm[1] < 1e-20)
    bone = SimpleNamespace(
        density_g_cm3=1.85,
        mass_fractions={"H": 0.047, "C": 0.144, "N": 0.042, "O": 0.446, "Mg": 0.002,
                        "P": 0.105, "S": 0.003, "Ca": 0.21, "Zn": 0.0001, "Na": 0.0001},
    )  # fmt: skip
    tb = N.build_nuclear_tables([bone])
    assert np.all(tb.macro_nonel_per_mm[0, -10:] > 1.5 * t.macro_nonel_per_mm[0, -10:])


@njit(cache=True)
def _sample_nonel_many(T, us, grid, p_prob, eps_icdf, edges, th_icdf):
    n = us.shape[0]
    alive = np.zeros(n, np.bool_)
    eps = np.zeros(n)
    th = np.zeros(n)
    for i in range(n):
        a, e, t = N.sample_nonelastic(
            T, us[i, 0], us[i, 1], us[i, 2], grid, p_prob, eps_icdf, edges, th_icdf
        )
        alive[i] = a
        eps[i] = e / T
        th[i] = t
    return alive, eps, th


@njit(cache=True)
def _sample_el_many(T, us, grid, icdf, mass):
    out = np.zeros((us.shape[0], 2))
    for i in range(us.shape[0]):
        e, t = N.sample_o_elastic(T, us[i], grid, icdf, mass)
        out[i, 0] = e
        out[i, 1] = t
    return out


def _ks(samples: np.ndarray, quantiles: np.ndarray, levels: np.ndarray) -> float:
    """Max |empirical CDF(q_l) - level_l| over the source quantiles."""
    s = np.sort(samples)
    emp = np.searchsorted(s, quantiles, side="right") / s.size
    inner = (levels > 0) & (levels < 1)
    return float(np.max(np.abs(emp[inner] - levels[inner])))


def test_nonelastic_sampler_matches_icru_derived_icdf(tables_200):
    t = tables_200
    rng = np.random.default_rng(11)
    n = 100_000
    us = rng.random((n, 3))
    alive, eps, th = _sample_nonel_many(
        200.0, us, t.energy_grid_MeV, t.nonel_p_prob, t.nonel_eps_icdf, t.nonel_eps_edges,
        t.nonel_theta_icdf_rad,
    )  # fmt: skip
    i = _i(200.0)
    has = us[:, 0] < P.LEAD_P_PROB[i]
    assert has.mean() == pytest.approx(P.LEAD_P_PROB[i], abs=0.005)
    # the eps distribution of events with a proton vs the stored (fit-script) quantiles
    assert _ks(eps[has], P.LEAD_EPS_ICDF[i], P.U_LEVELS_EPS) < 0.01
    # angles in the top eps bin vs the stored conditional ICDF
    j = P.LEAD_EPS_EDGES.size - 2
    top = has & (eps >= P.LEAD_EPS_EDGES[j])
    assert _ks(th[top], P.LEAD_THETA_ICDF_RAD[i, j], P.U_LEVELS_THETA) < 0.02
    # alive = has a proton and it goes forward
    np.testing.assert_array_equal(alive, has & (th < math.pi / 2) & (eps > 0))


def test_elastic_sampler_matches_icdf_and_kinematics(tables_200):
    t = tables_200
    rng = np.random.default_rng(12)
    us = rng.random(100_000)
    out = _sample_el_many(
        200.0, us, t.energy_grid_MeV, t.el_theta_icdf_rad, t.el_target_mass_MeV[0]
    )
    th = out[:, 1]
    # stored CM quantiles converted to the lab must match the sampled lab angles
    cm = P.EL_NUC_THETA_CM_ICDF_RAD[int(np.flatnonzero(P.EL_ENERGY_MEV == 200.0)[0])]
    lab = N._cm_to_lab_angle(200.0, cm, M_P, 14895.08)
    assert _ks(th, lab, P.U_LEVELS_EL) < 0.01
    assert th.min() >= math.radians(4.5) and np.all(out[:, 0] < 200.0)
    # recoil loss is tiny at small angles: T - T' ~ p^2 theta^2 / M
    p2 = 200.0 * (200.0 + 2 * M_P)
    np.testing.assert_allclose(200.0 - out[:, 0], p2 * (1 - np.cos(th)) / 14903.0, rtol=0.05)


def test_sampling_between_grid_energies_is_continuous(water_tables):
    t = water_tables
    g = t.energy_grid_MeV
    k = int(np.searchsorted(g, 150.0))
    args = (g, t.nonel_p_prob, t.nonel_eps_icdf, t.nonel_eps_edges, t.nonel_theta_icdf_rad)
    lo = N.sample_nonelastic(g[k] * (1 + 1e-9), 0.0, 0.7, 0.3, *args)
    hi = N.sample_nonelastic(g[k] * (1 - 1e-9), 0.0, 0.7, 0.3, *args)
    assert lo[1] == pytest.approx(hi[1], rel=1e-6) and lo[2] == pytest.approx(hi[2], rel=1e-6)


def _load_fit_script():
    """Import scripts/fit_nuclear.py (a developer tool, not part of the package)."""
    import importlib.util
    import sys

    path = Path(__file__).resolve().parents[1] / "scripts" / "fit_nuclear.py"
    if "fit_nuclear" not in sys.modules:
        spec = importlib.util.spec_from_file_location("fit_nuclear", path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["fit_nuclear"] = mod
        spec.loader.exec_module(mod)
    return sys.modules["fit_nuclear"]


@pytest.mark.skipif(not ICRU_DIR.is_dir(), reason="ICRU 63 tables not available here")
def test_committed_params_are_up_to_date(tmp_path):
    """Regenerate the parameters from the ICRU 63 files and compare with the committed ones."""
    mod = _load_fit_script()
    out = tmp_path / "params.py"
    assert mod.main(["--data", str(ICRU_DIR), "--out", str(out)]) == 0
    ns: dict = {}
    exec(out.read_text(), ns)  # our own generated file
    for name in P.__all__:
        np.testing.assert_allclose(ns[name], getattr(P, name), rtol=1e-4, atol=1e-9, err_msg=name)


@pytest.mark.skipif(not ICRU_DIR.is_dir(), reason="ICRU 63 tables not available here")
def test_leading_proton_model_agrees_with_brute_force_monte_carlo():
    """Independent check of the analytic leading-proton construction: draw the events
    (fast proton with prob. P_f from the DDX above T/2, Poisson slow protons from the DDX
    below T/2, the multiplicity deficit in the lowest bin), take the most energetic."""
    mod = _load_fit_script()
    blocks = {b["T"]: b for b in mod.parse_inel(ICRU_DIR / "O_inel.dat")}
    rng = np.random.default_rng(2026)
    for T in (100.0, 200.0):
        b = blocks[T]
        pr = b["part"]["proton"]
        e_rows, s_rows = pr["E"] / T, pr["int"] * T / b["sigma_b"]  # per event, per unit eps
        # piecewise-linear density -> fine histogram sampler
        x = np.linspace(0, 1, 4001)
        g = np.interp(x, e_rows, s_rows)
        mid = 0.5 * (x[1:] + x[:-1])
        w = 0.5 * (g[1:] + g[:-1]) * np.diff(x)
        fast = mid >= 0.5
        deficit = max(pr["mult"] - w.sum(), 0.0)
        low = np.where(mid <= e_rows[1], deficit * np.diff(x) / e_rows[1], 0.0)
        w_s = np.where(fast, 0.0, w) + low
        w_f = np.where(fast, w, 0.0)
        P_f, M_s = w_f.sum(), w_s.sum()
        n = 200_000
        lead = np.full(n, -1.0)
        has_f = rng.random(n) < P_f
        lead[has_f] = rng.choice(mid, size=has_f.sum(), p=w_f / P_f)
        n_s = rng.poisson(M_s, n)
        tot = n_s.sum()
        vals = rng.choice(mid, size=tot, p=w_s / M_s)
        owner = np.repeat(np.arange(n), n_s)
        mx = np.full(n, -1.0)
        np.maximum.at(mx, owner, vals)
        lead = np.where(has_f, lead, mx)
        exists = lead >= 0
        i = _i(T)
        assert exists.mean() == pytest.approx(P.LEAD_P_PROB[i], abs=0.005)
        assert lead[exists].mean() == pytest.approx(P.LEAD_MEAN_EPS[i], rel=0.01)
        assert _ks(lead[exists], P.LEAD_EPS_ICDF[i], P.U_LEVELS_EPS) < 0.01
