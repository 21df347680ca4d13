"""Figures of merit (ppnn.imaging.fom): MTF from an edge, RSP table, CIs, MetaImage."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import erf

from ppnn.imaging.fom import (
    ct_radial_esf, edge_fit_sigma_mm, error_map, gaussian_mtf10_lp_cm, insert_rsp_table, mean_abs_rsp_error_percent, mean_ci, mtf10_lp_cm, mtf_from_esf,
    write_mha,
)  # fmt: skip
from ppnn.imaging.wepl import true_rsp_map
from ppnn.sim.voxel_phantom import load_phantom, rasterise


@pytest.mark.parametrize("sigma_mm", [0.5, 1.0, 1.5])
def test_mtf10_of_a_gaussian_edge(sigma_mm: float) -> None:
    # Gaussian LSF: MTF(f) = exp(-2 pi^2 sigma^2 f^2), MTF10 = sqrt(ln 10 / 2) / (pi sigma)
    x = np.arange(-8, 8, 0.1) + 0.05
    esf = 200.0 + 11.0 * 0.5 * (1 + erf(-x / (sigma_mm * math.sqrt(2))))  # falling edge
    f, m = mtf_from_esf(x, esf)
    assert m[0] == pytest.approx(1.0)
    assert mtf10_lp_cm(f, m) == pytest.approx(10 * math.sqrt(math.log(10) / 2) / (math.pi * sigma_mm), rel=0.01)


def test_radial_esf_of_a_disc_and_rsp_table() -> None:
    ph = load_phantom("ctp404")
    g = rasterise(ph)
    edges = np.arange(-80.0, 80.01, 0.5)
    x = 0.5 * (edges[1:] + edges[:-1])
    z = 100.0 + x
    truth = true_rsp_map(g, edges, 100.0 + edges, energy_MeV=150.0, supersample=2)
    table = insert_rsp_table(truth, truth, x, z, ph)
    assert len(table) == 8 and mean_abs_rsp_error_percent(table) == 0.0
    biased = insert_rsp_table(truth * 1.01, truth, x, z, ph)
    assert mean_abs_rsp_error_percent(biased) == pytest.approx(1.0)
    bone = ph.labelled("insert:")[-1]
    r, esf = ct_radial_esf(truth, x, z, (bone.center_mm[0], bone.center_mm[2]), r_max_mm=12.0)
    assert np.nanmean(esf[:20]) == pytest.approx(truth.max(), rel=0.01) and esf[-1] == pytest.approx(1.0, abs=1e-6)
    # the edge is at the insert radius
    half = 0.5 * (np.nanmean(esf[:20]) + esf[-1])
    assert r[np.nonzero(esf < half)[0][0]] == pytest.approx(bone.radius_mm, abs=0.3)
    assert np.all(error_map(truth, truth) == 0)


def test_mean_ci() -> None:
    m, lo, hi = mean_ci([1.0, 2.0, 3.0])
    # t(0.975, 2) = 4.303; sd = 1 -> half width 4.303 / sqrt(3)
    assert m == 2.0 and hi - m == pytest.approx(4.3027 / math.sqrt(3), rel=1e-4) and lo < m


def test_write_mha_header_and_data(tmp_path) -> None:
    a = np.arange(12, dtype=np.float64).reshape(3, 4)
    p = write_mha(tmp_path / "img.mha", a, (0.5, 0.25), (10.0, -3.0))
    raw = p.read_bytes()
    head, data = raw.split(b"ElementDataFile = LOCAL\n")
    assert b"DimSize = 4 3" in head and b"ElementSpacing = 0.25 0.5" in head and b"Offset = -3 10" in head
    np.testing.assert_array_equal(np.frombuffer(data, "<f4").reshape(3, 4), a)
    assert [f.name for f in tmp_path.iterdir()] == ["img.mha"]  # no temporary left


def test_edge_fit_recovers_a_noisy_gaussian_edge() -> None:
    rng = np.random.default_rng(1)
    x = np.arange(-8, 8, 0.1) + 0.05
    esf = 1.0 + 0.7 * 0.5 * (1 + erf((x - 0.3) / (0.8 * math.sqrt(2)))) + rng.normal(0, 0.02, x.size)
    s, x0 = edge_fit_sigma_mm(x, esf)
    assert s == pytest.approx(0.8, rel=0.05) and x0 == pytest.approx(0.3, abs=0.05)
    assert gaussian_mtf10_lp_cm(0.5) == pytest.approx(6.8308, rel=1e-4)


def test_imaging_figures_are_pure_plotly() -> None:
    from ppnn.analysis.imaging_figures import images_figure, mtf_figure, mtf_table, profile_figure, profile_table

    x = np.arange(-5.0, 5.0, 0.5) + 0.25
    y = np.array([0.0, 0.5])
    truth = np.where(x < 0, 211.0, 200.0)[None, :].repeat(2, axis=0)
    imgs = {"mlp": truth + 0.1, "slp": truth - 0.1}
    fig = images_figure(imgs, x, y, truth=truth, difference=True)
    assert len(fig.data) == 2 and fig.layout.coloraxis.cmin == -fig.layout.coloraxis.cmax
    # equal scales: every panel's x axis is tied to its y axis at ratio 1 (a 160 x 160 mm slice draws square)
    assert [(fig.layout[f"xaxis{s}"].scaleanchor, fig.layout[f"xaxis{s}"].scaleratio) for s in ("", "2")] == \
        [("y", 1.0), ("y2", 1.0)]
    assert fig.layout.yaxis2.matches == "y"
    df = profile_table(imgs, x, y, axis="x", at_mm=0.0)
    assert set(df["method"]) == {"mlp", "slp"} and len(profile_figure(df).data) == 2
    xe = np.arange(-8, 8, 0.1) + 0.05
    esf = 200 + 11 * 0.5 * (1 + erf(-xe / (0.5 * math.sqrt(2))))
    tab, m10 = mtf_table({"mlp": (xe, esf)})
    assert m10["mlp"] == pytest.approx(6.83, rel=0.02) and len(mtf_figure(tab, m10).data) == 1


def test_blurred_disc_profile_centre_and_area() -> None:
    from ppnn.imaging.fom import blurred_disc_profile

    a, s = 1.0, 0.8
    # at the centre: the 2-D Gaussian's mass within a, 1 - exp(-a^2 / (2 s^2)); the area is the disc's, pi a^2
    assert blurred_disc_profile(0.0, a, s) == pytest.approx(1 - math.exp(-a * a / (2 * s * s)), rel=1e-9)
    r = np.linspace(0.0, 12.0, 24001)
    area = np.trapezoid(2 * np.pi * r * blurred_disc_profile(r, a, s), r)
    assert area == pytest.approx(math.pi * a * a, rel=1e-4)
    # a vanishing blur gives the disc itself
    assert blurred_disc_profile(np.array([0.5, 1.5]), a, 1e-3) == pytest.approx([1.0, 0.0], abs=1e-9)


@pytest.mark.parametrize("sigma_mm", [0.6, 1.2])
def test_rod_fit_recovers_the_blur_of_a_filtered_disc(sigma_mm: float) -> None:
    from scipy.ndimage import gaussian_filter

    from ppnn.imaging.fom import rod_fit

    # a 1 mm rod off the grid's points, blurred on a 0.02 mm grid by scipy's filter, sampled at 0.5 mm pixel centres
    fine = 0.02
    xf = np.arange(-8.0, 8.0, fine) + fine / 2
    zz, xx = np.meshgrid(xf, xf, indexing="ij")
    c = (0.13, -0.21)
    disc = ((xx - c[0]) ** 2 + (zz - c[1]) ** 2 < 1.0).astype(float)
    img = 1.0 + 1.1 * gaussian_filter(disc, sigma_mm / fine, mode="constant")
    step = 25  # 0.5 mm
    pix = img[12::step, 12::step]
    x = xf[12::step]
    rng = np.random.default_rng(3)
    noisy = pix + rng.normal(0.0, 0.01, pix.shape)
    fit = rod_fit(noisy, x, x, (0.0, 0.0), 1.0, r_max_mm=5.0)
    assert fit["sigma_mm"] == pytest.approx(sigma_mm, rel=0.05)
    assert fit["contrast"] == pytest.approx(1.1, rel=0.08) and fit["background"] == pytest.approx(1.0, abs=0.01)
    assert fit["center_shift_mm"] == pytest.approx(math.hypot(*c), abs=0.05)
    assert fit["mtf10_lp_cm"] == pytest.approx(gaussian_mtf10_lp_cm(fit["sigma_mm"]))
    assert fit["at_bound"] is False


def test_rod_fit_at_bound_flags_the_limits() -> None:
    from ppnn.imaging.fom import rod_fit_at_bound

    ok = {"sigma_mm": 0.6, "center_shift_mm": 0.2}
    assert not rod_fit_at_bound(ok, 1.0)
    assert rod_fit_at_bound({**ok, "sigma_mm": 0.02}, 1.0) and rod_fit_at_bound({**ok, "sigma_mm": 4.9}, 1.0, 5.0)
    assert not rod_fit_at_bound({**ok, "sigma_mm": 4.0}, 1.0, 5.0)
    assert rod_fit_at_bound({**ok, "center_shift_mm": 0.97}, 1.0) and rod_fit_at_bound(ok, 0.2)  # shift >= 95 % of r


def test_uniform_roi_error_keeps_away_from_edges() -> None:
    from ppnn.imaging.fom import uniform_roi_error

    truth = np.ones((40, 40))
    truth[10:30, 10:30] = 1.7  # a square of "bone" in "brain"
    img = truth.copy()
    img[truth > 1.5] *= 1.02
    img[10, 10:30] = 5.0  # a spoilt edge row: 2 pixels from the edge are left out
    bone = uniform_roi_error(img, truth, 1.5, 2.0, margin_px=2)
    assert bone["pixels"] == 16 * 16 and bone["error_percent"] == pytest.approx(2.0)
    assert bone["mean_abs_error_percent"] == pytest.approx(2.0)
    brain = uniform_roi_error(img, truth, 0.9, 1.2, margin_px=2)
    assert brain["pixels"] == 40 * 40 - 24 * 24 and brain["error_percent"] == pytest.approx(0.0)
