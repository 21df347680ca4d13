"""Imaging with a non-ideal scanner: voxel transport through tracker planes, radiograph and CT on measured inputs."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from ppnn.cli.main import main
from ppnn.core.errors import PhysicsConfigError, PPNNError
from ppnn.distributed.radiograph_job import RadiographJob
from ppnn.imaging.ct import CTConfig, make_ct_multi
from ppnn.imaging.path_models import block_inputs, path_model
from ppnn.imaging.radiograph import RadiographConfig, make_radiograph_multi, read_radiograph
from ppnn.nn.shipped import select_shipped_model
from ppnn.reco.registry import make_estimator
from ppnn.sim.phantom import water_phantom
from ppnn.sim.scanner import BeamShape, Scanner, entry_energy_MeV, load_scanner
from ppnn.sim.transport import MEASURED_FIELDS, SimulationConfig, simulate
from ppnn.sim.voxel_phantom import VoxelPhantom
from ppnn.sim.voxel_transport import VoxelSimulationConfig, iterate_voxel, simulate_voxel

SI = load_scanner("silicon-strip")


def _water_box() -> VoxelPhantom:
    return VoxelPhantom("water_box", 200.0, 1.0, "G4_WATER", (), x_range_mm=(-50, 50), y_range_mm=(-50, 50))


def test_voxel_transport_with_a_scanner_reproduces_the_slab_simulator_exactly() -> None:
    # the same scanner stages and random streams on both sides: a pencil through a voxelised water box
    # measures what the slab simulator measures, bit for bit (an independent transport of the phantom)
    a = simulate(SimulationConfig(water_phantom(200.0), 200.0, "em", 2000, 5, scanner=SI))
    b = simulate_voxel(VoxelSimulationConfig(_water_box(), 200.0, "em", 2000, 5, scanner=SI))
    assert a.n_tracks == b.n_tracks > 1500
    for k in ("x_mm", "y_mm", "energy_out_MeV", "theta_in_rad", *MEASURED_FIELDS, "x_hits_mm"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert b.meta.extra["scanner"]["name"] == "silicon-strip"
    # the ideal scanner and no scanner: today's tracks, no measured fields
    c = simulate_voxel(VoxelSimulationConfig(_water_box(), 200.0, "em", 500, 5, scanner=load_scanner("ideal")))
    d = simulate_voxel(VoxelSimulationConfig(_water_box(), 200.0, "em", 500, 5))
    np.testing.assert_array_equal(c.x_mm, d.x_mm)
    np.testing.assert_array_equal(c.energy_out_MeV, d.energy_out_MeV)
    assert c.x_in_meas_mm is None


def test_field_beam_through_the_trackers_is_the_field_and_measures_like_the_pencil() -> None:
    field = (-30.0, 10.0)
    cfg = VoxelSimulationConfig(_water_box(), 200.0, "em", 3000, 8, beam="field", field_x_mm=field,
                                field_y_mm=(-1.0, 1.0), plane_spacing_mm=200.0, scanner=SI)
    rows = {k: np.concatenate([r[k] for r, _ in iterate_voxel(cfg)])
            for k in ("x_mm", "x_in_meas_mm", "x_out_meas_mm", "energy_out_MeV", "energy_out_meas_MeV")}
    x0 = rows["x_mm"][:, 0]
    # entry points uniform over the field (the centred parallel beam of the upstream stage, shifted):
    # mean at the centre within 3 standard errors, the range within 1 mm of the field's edges
    assert abs(x0.mean() - (-10.0)) < 3 * 40.0 / math.sqrt(12 * x0.size)
    assert field[0] - 1.0 < x0.min() < field[0] + 1.0 and field[1] - 1.0 < x0.max() < field[1] + 1.0
    # the tracker's entry error equals that of the pencil through the slab simulator (same planes)
    pen = simulate(SimulationConfig(water_phantom(200.0), 200.0, "em", 3000, 9, 200.0, scanner=SI))
    rms_field = float(np.std(rows["x_in_meas_mm"] - x0))
    rms_pencil = float(np.std(pen.x_in_meas_mm - pen.x_mm[:, 0]))
    assert 0.05 < rms_pencil < 0.5
    assert rms_field == pytest.approx(rms_pencil, rel=0.1)
    # a 1 % energy detector: exit-energy reading spread ~1 % of ~125 MeV
    de = rows["energy_out_meas_MeV"] - rows["energy_out_MeV"]
    assert 0.8 < float(np.std(de)) < 2.0


def test_scanner_with_its_own_beam_and_missing_measurement_are_refused() -> None:
    beamy = Scanner(name="cone", upstream=SI.upstream, downstream=SI.downstream,
                    beam=BeamShape(kind="cone", source_distance_mm=2000.0, field_x_mm=100.0, field_y_mm=100.0))
    with pytest.raises(PhysicsConfigError, match="defines a beam"):
        VoxelSimulationConfig(_water_box(), scanner=beamy)
    rows = {"x_mm": np.zeros((2, 2), np.float32), "y_mm": np.zeros((2, 2), np.float32),
            **{k: np.zeros(2, np.float32) for k in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad",
                                                  "energy_in_MeV", "energy_out_MeV")}}
    assert block_inputs(rows)["x_in_mm"].shape == (2,)
    with pytest.raises(PPNNError, match="no measured fields"):
        block_inputs(rows, SI, 199.0)
    cfg = RadiographConfig("resolution_d100", n_protons=100, n_sigma=0.0, scanner=SI)
    with pytest.raises(PPNNError, match="ideal scanner only"):
        RadiographJob.make(cfg, 100)


def test_path_model_gives_the_scanner_to_the_methods_built_for_it() -> None:
    z = np.linspace(0.0, 200.0, 3)
    pm = path_model("mlp-tracker", z, energy_MeV=200.0, thickness_mm=200.0, physics="full", scanner=SI)
    assert pm.scanner is SI and pm.energy_in_MeV == pytest.approx(entry_energy_MeV(SI, 200.0))
    assert 198.0 < pm.energy_in_MeV < 200.0  # 1.6 mm of silicon and 150 mm of air upstream
    thick = load_scanner("thick-tracker")
    pt = path_model("mlp-tracker", z, energy_MeV=200.0, thickness_mm=200.0, physics="full", scanner=thick)
    x_in, th_in = np.array([0.0]), np.array([0.01])
    x_out, th_out = np.array([2.0]), np.array([0.02])
    # a coarser tracker trusts the measured entry less: the tracker-aware paths differ
    assert not np.allclose(pm.estimator.predict(x_in, th_in, x_out, th_out),
                           pt.estimator.predict(x_in, th_in, x_out, th_out))
    # the ideal scanner is no scanner
    assert path_model("mlp", z, energy_MeV=200.0, thickness_mm=200.0, physics="full",
                      scanner=load_scanner("ideal")).scanner is None


@pytest.fixture(scope="module")
def rads() -> dict:
    kw = dict(depth_mm=100.0, n_protons=6000, seed=4, physics="em", field_x_mm=(-30.0, -10.0),
              field_y_mm=(-1.0, 1.0), pixel_mm=1.0, profile_bin_mm=0.5)
    ms = ["slp", "mlp", "mlp-tracker", "csp-opt"]
    return {s: make_radiograph_multi(RadiographConfig("resolution_d100", **kw, **({} if s is None else {"scanner": s})),
                                     ms) for s in (None, "ideal", "silicon-strip")}


def test_radiograph_scanner_ideal_is_bit_identical_and_a_real_one_changes_the_inputs(rads: dict) -> None:
    for m, r in rads[None].items():
        q = rads["ideal"][m]
        np.testing.assert_array_equal(r.wepl_mm, q.wepl_mm)
        np.testing.assert_array_equal(r.counts, q.counts)
        np.testing.assert_array_equal(r.profile_wepl_mm, q.profile_wepl_mm)
        assert r.meta["config"] == q.meta["config"] and "scanner" not in r.meta["config"]
        s = rads["silicon-strip"][m]
        assert s.meta["config"]["scanner"]["name"] == "silicon-strip"
        assert not np.array_equal(np.nan_to_num(r.wepl_mm), np.nan_to_num(s.wepl_mm))
        # same phantom, same truth; the WEPL from the measured energy still matches it behind the water
        np.testing.assert_array_equal(r.wepl_true_mm, s.wepl_true_mm)
        assert np.nanmean(s.wepl_mm[:, 14:19]) == pytest.approx(200.0, abs=1.5), m


def test_ct_scanner_ideal_is_bit_identical_and_a_real_one_changes_the_slice() -> None:
    kw = dict(n_protons=3000, n_angles=4, seed=2, physics="em", pixel_mm=4.0, sart_iterations=1)
    a = make_ct_multi(CTConfig("ctp404", **kw), ["slp", "mlp"])
    b = make_ct_multi(CTConfig("ctp404", scanner="ideal", **kw), ["slp", "mlp"])
    c = make_ct_multi(CTConfig("ctp404", scanner="silicon-strip", **kw), ["slp", "mlp", "mlp-tracker"])
    for m in ("slp", "mlp"):
        np.testing.assert_array_equal(a[m].rsp, b[m].rsp)
        np.testing.assert_array_equal(a[m].extra["rsp_sart"], b[m].extra["rsp_sart"])
        assert a[m].meta["config"] == b[m].meta["config"]
        assert not np.array_equal(a[m].rsp, c[m].rsp)
    assert c["mlp-tracker"].meta["config"]["scanner"]["name"] == "silicon-strip"


def test_ppnn_plus_paths_in_the_imaging_path_are_its_two_projection_predictions() -> None:
    z = np.linspace(0.0, 200.0, 201)
    pm = path_model("ppnn-plus", z, energy_MeV=200.0, thickness_mm=200.0, physics="full")
    rng = np.random.default_rng(3)
    n = 50
    rows = {"x_mm": np.stack([rng.normal(0, 1, n), rng.normal(0, 3, n)], 1).astype(np.float32),
            "y_mm": np.stack([rng.normal(0, 1, n), rng.normal(0, 3, n)], 1).astype(np.float32),
            **{k: rng.normal(0, 0.02, n).astype(np.float32)
               for k in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad")},
            "energy_in_MeV": np.full(n, 200.0, np.float32),
            "energy_out_MeV": rng.normal(110.0, 2.0, n).astype(np.float32)}
    model = select_shipped_model(energy_MeV=200.0, z_mm=z, phantom=water_phantom(200.0).to_json_dict(),
                                 physics="full", arch="ppnn-plus")
    est = make_estimator("ppnn-plus", z, energy_MeV=200.0, model=model)
    want_y = est.predict(rows["y_mm"][:, 0], rows["phi_in_rad"], rows["y_mm"][:, -1], rows["phi_out_rad"],
                         other_in_mm=rows["x_mm"][:, 0], other_ang_in_rad=rows["theta_in_rad"],
                         other_out_mm=rows["x_mm"][:, -1], other_ang_out_rad=rows["theta_out_rad"],
                         energy_out_MeV=rows["energy_out_MeV"])
    np.testing.assert_array_equal(pm.positions(rows, "y"), want_y)
    assert not np.allclose(pm.positions(rows, "x"), want_y)


def test_cli_radiograph_scanner_option(tmp_path, capsys) -> None:
    out = tmp_path / "r.h5"
    base = ["radiograph", "--protons", "2000", "--physics", "em", "--field-x-mm", "-30", "-10", "--pixel-mm", "1",
            "--no-progress"]
    assert main([*base, "--scanner", "nope", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ppnn radiograph: error:") and "nope" in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []
    assert main([*base, "--scanner", "silicon-strip", "--out", str(out)]) == 0
    assert read_radiograph(out).meta["config"]["scanner"]["name"] == "silicon-strip"
    assert main([*base, "--scanner", "ideal", "--out", str(tmp_path / "i.h5")]) == 0
    assert main([*base, "--out", str(tmp_path / "n.h5")]) == 0
    np.testing.assert_array_equal(read_radiograph(tmp_path / "i.h5").wepl_mm, read_radiograph(tmp_path / "n.h5").wepl_mm)


def _bench_module():
    # bench/ is not a package: load the script as a module (its functions are pure)
    spec = importlib.util.spec_from_file_location("bench_imaging", Path(__file__).parents[1] / "bench" / "bench_imaging.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_ct_seed_summary_and_goals_at_the_ci_bounds() -> None:
    bench = _bench_module()

    def row(err: float, mtf: float) -> dict:
        edge = {"mtf10_lp_cm": mtf, "erf_fit_mtf10_lp_cm": mtf - 0.5}
        table = [{"insert": "bone", "error_percent": -err}, {"insert": "lung", "error_percent": err / 2}]
        return {k: {"mean_abs_rsp_error_percent": err, "inserts": table, "bone_insert_edge": edge}
                for k in ("fbp", "fbp_central", "sart")}

    per_seed = {1: {"slp": row(0.3, 3.6), "mlp": row(0.10, 7.0)}, 2: {"slp": row(0.2, 3.8), "mlp": row(0.12, 7.4)},
                3: {"slp": row(0.25, 3.7), "mlp": row(0.08, 6.9)}}
    s = bench.ct_seed_summary(per_seed)
    v = np.array([7.0, 7.4, 6.9])
    half = stats.t.ppf(0.975, 2) * v.std(ddof=1) / math.sqrt(3)  # independent t interval
    assert s["mlp"]["fbp"]["mtf10_lp_cm"]["ci95"] == pytest.approx([v.mean() - half, v.mean() + half])
    assert s["slp"]["sart"]["insert_error_percent"]["bone"]["mean"] == pytest.approx(-0.25)
    g = bench.ct_goals(s)
    assert g["methods"] == ["mlp"] and g["mlp"]["rsp_error_upper_bound_le_0_5"] and g["mlp"]["mtf10_lower_bound_ge_5"]
    assert g["slp_mtf10_upper_bound_below_their_lower_bounds"] and g["slp_erf_mtf10_upper_bound_below_their_lower_bounds"]
    per_seed[3]["mlp"] = row(0.9, 2.0)  # one bad seed widens the interval past both goals
    g = bench.ct_goals(bench.ct_seed_summary(per_seed))
    assert not g["mlp"]["rsp_error_upper_bound_le_0_5"] and not g["mlp"]["mtf10_lower_bound_ge_5"]
