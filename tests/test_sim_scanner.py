"""Scanner: config, TOML/JSON, today's tracks bit for bit, tracker resolution vs Highland, beams, files."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest

from ppnn.core.errors import PhysicsConfigError
from ppnn.io.trackset import read_trackset
from ppnn.sim.phantom import slab_phantom, water_phantom
from ppnn.sim.scanner import (
    SCANNER_NAMES,
    BeamShape,
    EnergyDetector,
    Scanner,
    TrackerPlane,
    energy_before_MeV,
    energy_loss_MeV,
    extrapolate_to_surface,
    highland_theta0_rad,
    load_scanner,
    scanner_from_dict,
)
from ppnn.sim.transport import (
    MEASURED_FIELDS,
    SimulationConfig,
    build_kernel_tables,
    run_chunk,
    simulate,
    simulate_to_file,
)

_FIELDS = ("x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad",
           "energy_in_MeV", "energy_out_MeV", "nuclear")  # fmt: skip

# SHA-256 of the track arrays (+ mean 1/(beta^2 p^2)) simulated with the code BEFORE the scanner
# existed (commit 57201aa, /tmp script run on this project's machine, 1 and 2 threads alike).
# The simulator uses numba fastmath: a different CPU or numba/LLVM version may change the last
# bits of every track and hence these hashes; the ideal-vs-no-scanner test below does not depend on it.
_PRE_SCANNER_HASHES = {
    "water200_full": (2483, "a975171f9472108307c94ec575ad44b67236e4fd01a1061f270b2d72a945e447"),
    "slab230_em_spot": (2000, "1a3fccd945d37e2e30d2f66634806043c0d90ccf4b2e6b6a8fc8eaeb6706c43a"),
}


def _hash(ts) -> str:
    m = hashlib.sha256()
    for k in _FIELDS:
        m.update(np.ascontiguousarray(getattr(ts, k)).tobytes())
    m.update(np.ascontiguousarray(ts.mean_inv_beta2p2_MeV2).tobytes())
    return m.hexdigest()


def _reference_configs(**kw) -> dict[str, SimulationConfig]:
    return {
        "water200_full": SimulationConfig(phantom=water_phantom(200.0), energy_MeV=200.0, physics="full",
                                          n_protons=3000, seed=7, **kw),
        "slab230_em_spot": SimulationConfig(phantom=slab_phantom(), energy_MeV=230.0, physics="em", n_protons=2000,
                                            seed=11, spot_sigma_mm=2.0, divergence_sigma_rad=0.003,
                                            plane_spacing_mm=2.0, **kw),
    }  # fmt: skip


# --------------------------------------------------------------------------- config
def test_shipped_scanners_load_and_round_trip_through_json() -> None:
    for name in SCANNER_NAMES:
        sc = load_scanner(name)
        assert sc.name == name
        assert scanner_from_dict(json.loads(json.dumps(sc.to_json_dict()))) == sc
    assert load_scanner("ideal").is_ideal and load_scanner(None).is_ideal
    si = load_scanner("silicon-strip")
    assert not si.is_ideal and len(si.upstream) == 2 and len(si.downstream) == 2
    # 228 um pitch / sqrt(12) (binary strips), 2 x 400 um of silicon per x-y plane, 10 cm pairs
    assert si.upstream[0].sigma_p_mm == pytest.approx(0.228 / math.sqrt(12), abs=1e-4)
    assert si.upstream[0].radiation_lengths == pytest.approx(0.8 / 93.70, rel=1e-9)
    assert si.upstream[0].distance_mm - si.upstream[1].distance_mm == 100.0
    assert si.plane_z_mm(200.0).tolist() == [-150.0, -50.0, 250.0, 350.0]
    assert load_scanner("thick-tracker").downstream[0].radiation_lengths == pytest.approx(0.01)


def test_toml_and_json_files(tmp_path) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text('name = "t"\ngap = "air"\n[[upstream]]\ndistance_mm = 20\nsigma_p_mm = 0.1\nx_over_X0 = 0.005\n'
                    '[[upstream]]\ndistance_mm = 120\n[[downstream]]\ndistance_mm = 10\n[[downstream]]\ndistance_mm = 60\n'
                    '[energy_detector]\nresolution_MeV = 0.5\n[beam]\nkind = "cone"\nsource_distance_mm = 1000\n'
                    'field_x_mm = 50\nfield_y_mm = 40\n')  # fmt: skip
    sc = load_scanner(toml)
    assert [p.distance_mm for p in sc.upstream] == [120.0, 20.0]  # beam order: far to near
    assert sc.upstream[1].thickness_mm == pytest.approx(0.005 * 93.70)
    assert sc.beam.kind == "cone" and sc.energy_detector.resolution_MeV == 0.5
    js = tmp_path / "s.json"
    js.write_text(json.dumps(sc.to_json_dict()))
    assert load_scanner(js) == sc


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('[[upstream]]\ndistance_mm = 10\n', "1 plane"),
        ('[[upstream]]\ndistance_mm = 10\nthickness_mm = 1\nx_over_X0 = 0.5\n[[upstream]]\ndistance_mm = 20\n', "not both"),
        ('[[downstream]]\ndistance_mm = -1\n[[downstream]]\ndistance_mm = 20\n', "distance_mm must be > 0"),
        ('[[downstream]]\ndistance_mm = 10\nmaterial = "G4_LEAD"\n[[downstream]]\ndistance_mm = 20\n', "unknown tracker material"),
        ('gap = "helium"\n', "gap must be one of"),
        ('colour = "red"\n', "unknown key"),
        ('[beam]\nkind = "cone"\nfield_x_mm = 1\nfield_y_mm = 1\n', "source_distance_mm > 0"),
        ('[energy_detector]\nresolution_percent = -1\n', "resolution_percent must be >= 0"),
        ('name = ', "not valid TOML"),
    ],
)
def test_bad_scanner_files_give_one_line(tmp_path, text: str, match: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(PhysicsConfigError, match=match) as exc:
        load_scanner(p)
    assert "\n" not in str(exc.value)


def test_bad_names_and_conflicting_beam() -> None:
    with pytest.raises(PhysicsConfigError, match="neither a shipped scanner"):
        load_scanner("no-such-scanner")
    with pytest.raises(PhysicsConfigError, match="no such file"):
        load_scanner("/nonexistent/s.toml")
    sc = Scanner(name="b", beam=BeamShape(kind="parallel", field_x_mm=10, field_y_mm=10))
    with pytest.raises(PhysicsConfigError, match="give the beam in one place"):
        SimulationConfig(phantom=water_phantom(), energy_MeV=200.0, spot_sigma_mm=1.0, scanner=sc)


def test_highland_against_pdg_numbers() -> None:
    # independent evaluation of PDG 2022 eq. 34.15 for 0.8 mm Si (x/X0 = 0.8/93.7) at 200 MeV
    m_p = 938.27208816  # MeV (CODATA 2018)
    e = 200.0
    pc = math.sqrt(e * (e + 2 * m_p))
    beta = pc / (e + m_p)
    x = 0.8 / 93.7
    want = 13.6 / (beta * pc) * math.sqrt(x) * (1 + 0.038 * math.log(x / beta**2))
    assert float(highland_theta0_rad(x, e)) == pytest.approx(want, rel=1e-12)
    assert 2.5e-3 < want < 3.5e-3  # about 3 mrad
    assert float(highland_theta0_rad(0.0, e)) == 0.0


def test_extrapolation_and_energy_inversion() -> None:
    z = np.array([-150.0, -50.0])
    hits = np.array([[1.0, 2.0], [0.0, 0.0]])
    pos, ang = extrapolate_to_surface(z, hits, 0.0)
    np.testing.assert_allclose(pos, [2.5, 0.0])
    np.testing.assert_allclose(ang, [math.atan(0.01), 0.0])
    planes = load_scanner("silicon-strip").downstream
    e_out = np.array([80.0, 120.0])
    loss = energy_loss_MeV(planes, e_out)
    # 1.6 mm of Si (0.373 g/cm2); PSTAR-like mass stopping power of Si ~ 6.9 (80 MeV) and
    # ~ 5.1 MeV cm2/g (120 MeV): about 2.6 and 1.9 MeV
    assert 2.3 < loss[0] < 2.9 and 1.7 < loss[1] < 2.1
    np.testing.assert_allclose(energy_before_MeV(planes, e_out - loss), e_out, atol=1e-3)


# --------------------------------------------------------------------------- bit identity
def test_no_scanner_and_ideal_scanner_give_the_pre_scanner_tracks() -> None:
    ideal = load_scanner("ideal")
    for name, cfg in _reference_configs().items():
        a = simulate(cfg)
        b = simulate(_reference_configs(scanner=ideal)[name])
        for k in _FIELDS:
            assert np.array_equal(getattr(a, k), getattr(b, k)), (name, k)
        assert not b.optional_fields()  # no measured fields for the ideal scanner
        n, digest = _PRE_SCANNER_HASHES[name]
        assert a.n_tracks == n
        assert _hash(a) == digest, f"{name}: tracks differ from the pre-scanner simulator"


def test_detector_only_scanner_keeps_the_true_tracks() -> None:
    cfg = _reference_configs()["water200_full"]
    sc = Scanner(name="det", energy_detector=EnergyDetector(resolution_percent=1.0))
    b = simulate(_reference_configs(scanner=sc)["water200_full"])
    a = simulate(cfg)
    for k in _FIELDS:
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    # no planes: surfaces measured exactly; the reading is smeared by 1 %
    np.testing.assert_array_equal(b.x_in_meas_mm, b.x_mm[:, 0])
    np.testing.assert_array_equal(b.theta_out_meas_rad, b.theta_out_rad)
    rel = (b.energy_meas_MeV - b.energy_out_MeV) / b.energy_out_MeV
    assert abs(rel.std() - 0.01) < 0.001 and abs(rel.mean()) < 0.001


# --------------------------------------------------------------------------- tracker physics
def _pair_scanner(sigma_p_mm: float, x_over_X0: float, spacing_mm: float, gap: str = "vacuum") -> Scanner:
    up = (TrackerPlane(30.0 + spacing_mm, sigma_p_mm, x_over_X0=x_over_X0), TrackerPlane(30.0, sigma_p_mm, x_over_X0=x_over_X0))
    down = (TrackerPlane(30.0, sigma_p_mm, x_over_X0=x_over_X0), TrackerPlane(30.0 + spacing_mm, sigma_p_mm, x_over_X0=x_over_X0))
    return Scanner(name="pair", upstream=up, downstream=down, gap=gap)


@pytest.mark.parametrize(("sigma_p_mm", "x_over_X0", "spacing_mm"), [(0.066, 0.0085, 100.0), (0.15, 0.01, 50.0), (0.0, 0.005, 100.0), (0.2, 0.0, 40.0)])
def test_pair_angular_resolution_matches_sqrt2_sigma_over_d_and_highland(sigma_p_mm, x_over_X0, spacing_mm) -> None:
    """Measured minus true angle at each face: sqrt(2 sigma_p^2 / d^2 + theta0^2), within 5 %.

    Upstream: the hits measure the direction before the near plane, which then kicks
    the proton (Highland at the beam energy after the far plane).  Downstream: the
    near plane kicks it between the two hits (Highland at the exit energy).
    """
    sc = _pair_scanner(sigma_p_mm, x_over_X0, spacing_mm)
    cfg = SimulationConfig(phantom=water_phantom(200.0), energy_MeV=200.0, physics="em", n_protons=20_000, seed=3,
                           scanner=sc)  # fmt: skip
    out = run_chunk(cfg, build_kernel_tables(cfg), 0, cfg.n_protons)
    a = out["alive"]
    for tag, true_angle, e in (("in", out["theta_in_rad"], out["energy_in_MeV"]),
                               ("out", out["theta_out_rad"], out["energy_out_MeV"])):
        for meas, truth in ((f"theta_{tag}_meas_rad", true_angle), (f"phi_{tag}_meas_rad",
                            out["phi_in_rad"] if tag == "in" else out["phi_out_rad"])):
            d = (out[meas] - truth)[a].astype(np.float64)
            th0 = highland_theta0_rad(x_over_X0, e[a].astype(np.float64))
            want = math.sqrt(2 * sigma_p_mm**2 / spacing_mm**2 + float(np.mean(th0**2)))
            assert d.std() == pytest.approx(want, rel=0.05), (meas, d.std(), want)
            assert abs(d.mean()) < 4 * want / math.sqrt(a.sum())
    # the measured position at the face: sigma_p at the near plane plus the angle error over 30 mm
    d = (out["x_in_meas_mm"] - out["x_mm"][:, 0])[a].astype(np.float64)
    th_in = float(np.mean(highland_theta0_rad(x_over_X0, out["energy_in_MeV"][a].astype(np.float64)) ** 2))
    # x_face = x_near + 30 theta_meas; truth = x_near_true + 30 (theta_before + kick)
    want = math.sqrt(sigma_p_mm**2 + 30.0**2 * th_in + 30.0**2 * 2 * sigma_p_mm**2 / spacing_mm**2
                     + 2 * 30.0 * sigma_p_mm**2 / spacing_mm)
    assert d.std() == pytest.approx(want, rel=0.05)


def test_tracker_material_slows_and_air_scatters() -> None:
    vac = _pair_scanner(0.0, 0.0085, 100.0)
    air = _pair_scanner(0.0, 0.0085, 100.0, gap="air")
    res = {}
    for name, sc in (("vac", vac), ("air", air)):
        cfg = SimulationConfig(phantom=water_phantom(200.0), energy_MeV=200.0, n_protons=4000, seed=2, scanner=sc)
        res[name] = run_chunk(cfg, build_kernel_tables(cfg), 0, cfg.n_protons)
    e_in = res["vac"]["energy_in_MeV"]
    # two planes of 0.797 mm Si: Bethe ~ 0.78 MeV/mm at 200 MeV
    loss = 200.0 - float(e_in.mean())
    assert 1.0 < loss < 1.6
    assert float(res["air"]["energy_in_MeV"].mean()) < float(e_in.mean())  # 130 mm of air: ~0.03 MeV more
    w_vac = np.std(res["vac"]["theta_in_rad"])
    w_air = np.std(res["air"]["theta_in_rad"])
    assert w_air > w_vac  # air scatters: 0.1 m of air is 3.3e-4 X0


# --------------------------------------------------------------------------- beams
def _beam_run(beam: BeamShape, n: int = 4000) -> dict[str, np.ndarray]:
    sc = Scanner(name="beam", beam=beam)
    cfg = SimulationConfig(phantom=water_phantom(50.0), energy_MeV=200.0, n_protons=n, seed=9, scanner=sc)
    return run_chunk(cfg, build_kernel_tables(cfg), 0, n)


def test_beam_shapes_at_the_entrance() -> None:
    par = _beam_run(BeamShape(kind="parallel", field_x_mm=60.0, field_y_mm=20.0))
    x0, y0 = par["x_mm"][:, 0], par["y_mm"][:, 0]
    assert np.all(np.abs(x0) <= 30.0) and np.all(np.abs(y0) <= 10.0)
    assert np.std(x0) == pytest.approx(60 / math.sqrt(12), rel=0.05)  # uniform over the field
    assert np.all(par["theta_in_rad"] == 0.0)
    cone = _beam_run(BeamShape(kind="cone", source_distance_mm=1000.0, field_x_mm=100.0, field_y_mm=100.0))
    # rays from the source: angle = atan(x / D) at the entrance plane
    np.testing.assert_allclose(cone["theta_in_rad"], np.arctan(cone["x_mm"][:, 0] / 1000.0), atol=1e-6)
    spots = ((-10.0, 0.0), (10.0, 5.0))
    sc = _beam_run(BeamShape(kind="scanned", spot_sigma_mm=1.0, spot_positions_mm=spots))
    even = sc["x_mm"][0::2, 0]
    odd = sc["x_mm"][1::2, 0]
    assert even.mean() == pytest.approx(-10.0, abs=0.1) and odd.mean() == pytest.approx(10.0, abs=0.1)
    assert np.std(even) == pytest.approx(1.0, rel=0.06)
    grid = BeamShape(kind="scanned", spot_spacing_mm=10.0, field_x_mm=20.0, field_y_mm=10.0)
    assert grid.spots_mm().shape == (6, 2)
    pen = _beam_run(BeamShape(kind="pencil", energy_spread_percent=1.0))
    assert np.std(pen["energy_in_MeV"]) == pytest.approx(2.0, rel=0.06)  # 1 % of 200 MeV


def test_scanner_file_round_trip_and_determinism(tmp_path) -> None:
    sc = load_scanner("silicon-strip")
    cfg = SimulationConfig(phantom=water_phantom(100.0), energy_MeV=150.0, physics="full", n_protons=1500, seed=4,
                           scanner=sc, chunk_size=500)  # fmt: skip
    ts = simulate(cfg)
    path = simulate_to_file(cfg, tmp_path / "s.h5")
    back = read_trackset(path)
    for k in (*_FIELDS, *MEASURED_FIELDS, "x_hits_mm", "y_hits_mm"):
        assert np.array_equal(getattr(ts, k), getattr(back, k)), k
    assert back.x_hits_mm.shape == (back.n_tracks, 4)
    assert back.meta.extra["scanner"]["name"] == "silicon-strip"
    assert back.meta.extra["scanner_plane_z_mm"] == [-150.0, -50.0, 150.0, 250.0]
    # chunking does not change the result; the measurement has its own stream
    one = simulate(SimulationConfig(**{**cfg.__dict__, "chunk_size": 1500}))
    assert np.array_equal(one.x_hits_mm, ts.x_hits_mm) and np.array_equal(one.energy_meas_MeV, ts.energy_meas_MeV)
    # hits at the downstream near plane: exit position + 50 mm slope, smeared by sigma_p and by
    # the scattering in 50 mm of air (continuous medium: lateral sigma = D theta0 / sqrt(3))
    pred = ts.x_mm[:, -1] + 50.0 * np.tan(ts.theta_out_rad)
    th_air = float(highland_theta0_rad(50.0 / 303.9e3, float(ts.energy_out_MeV.mean())))
    want = math.hypot(sc.downstream[0].sigma_p_mm, 50.0 * th_air / math.sqrt(3))
    assert np.std(ts.x_hits_mm[:, 2] - pred) == pytest.approx(want, rel=0.1)


def test_cli_simulate_scanner(tmp_path, capsys) -> None:
    from ppnn.cli.main import main

    base = ["simulate", "--thickness-mm", "50", "--energy-MeV", "150", "--physics", "em", "--protons", "300",
            "--seed", "2", "--no-progress"]  # fmt: skip
    outs = {}
    for tag, extra in (("none", []), ("ideal", ["--scanner", "ideal"]), ("si", ["--scanner", "silicon-strip"])):
        outs[tag] = tmp_path / f"{tag}.h5"
        assert main([*base, *extra, "--out", str(outs[tag])]) == 0
    a, b, c = (read_trackset(outs[k]) for k in ("none", "ideal", "si"))
    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in _FIELDS)
    assert not b.optional_fields() and c.x_hits_mm.shape == (c.n_tracks, 4)
    (tmp_path / "bad.toml").write_text("gap = 'water'\n")
    for arg, msg in (("nope", "neither a shipped scanner"), (str(tmp_path / "bad.toml"), "gap must be one of"),
                     (str(tmp_path / "missing.json"), "no such file")):
        capsys.readouterr()
        assert main([*base, "--scanner", arg, "--out", str(tmp_path / "bad.h5")]) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1
    assert not (tmp_path / "bad.h5").exists()


def test_scanner_datasets_have_disjoint_seeds() -> None:
    from ppnn.sim.datasets import DEFAULT_DATASETS
    from ppnn.sim.scanner_datasets import SCANNER_DATASETS, scanner_training_config

    eval_seeds = {c.seed for c in (*DEFAULT_DATASETS.values(), *SCANNER_DATASETS.values())}
    assert len(eval_seeds) == len(DEFAULT_DATASETS) + len(SCANNER_DATASETS)
    tc = scanner_training_config("water200_full_silicon-strip", 1000, seed=3)
    assert tc.n_protons == 1000 and tc.seed not in eval_seeds and tc.scanner == load_scanner("silicon-strip")
    with pytest.raises(PhysicsConfigError, match="unknown scanner data set"):
        scanner_training_config("water200_full_pixels", 10)
