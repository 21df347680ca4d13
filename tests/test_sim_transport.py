"""Monte Carlo transport: invariants, reproducibility, reference widths, errors, files and CLI."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ppnn.core.gaussian import fit_core_gaussian
from ppnn.core.errors import PhysicsConfigError
from ppnn.sim.phantom import Phantom, Slab, slab_phantom, water_phantom
from ppnn.io.trackset import NUCLEAR_ELASTIC, NUCLEAR_NONE, NUCLEAR_NONELASTIC, TrackSet, read_trackset
from ppnn.sim.transport import SimulationConfig, build_kernel_tables, plane_depths_mm, run_chunk, simulate, simulate_to_file

WATER = water_phantom(200.0)


def _cfg(**kw) -> SimulationConfig:
    base = {"phantom": WATER, "energy_MeV": 200.0, "physics": "em", "n_protons": 2000, "seed": 3}
    base.update(kw)
    return SimulationConfig(**base)


@pytest.fixture(scope="module")
def full_chunk() -> dict[str, np.ndarray]:
    cfg = _cfg(physics="full", n_protons=4000, phantom=slab_phantom(), energy_MeV=230.0)
    return run_chunk(cfg, build_kernel_tables(cfg), 0, cfg.n_protons)


def test_in_kernel_normal_generator() -> None:
    from numba import njit, uint64

    from ppnn.sim.kernel_random import normal

    @njit
    def draw(n, seed):
        st = uint64(seed)
        out = np.empty(n)
        for i in range(n):
            st, out[i] = normal(st)
        return out

    g = draw(1_000_000, 12345)
    assert abs(g.mean()) < 0.005 and abs(g.var() - 1.0) < 0.005
    assert np.mean(np.abs(g) > 3.0) == pytest.approx(0.0026998, rel=0.05)  # 2 Phi(-3)
    assert np.mean(np.abs(g) > 1.0) == pytest.approx(0.3173105, rel=0.005)  # 2 Phi(-1)
    assert np.max(np.abs(g)) > 4.0  # the tail beyond the ziggurat base (r = 3.44) is sampled


def test_planes_every_mm_and_slab_faces() -> None:
    z = plane_depths_mm(200.0, 1.0)
    assert z.size == 201 and z[0] == 0.0 and z[-1] == 200.0
    np.testing.assert_allclose(np.diff(z), 1.0)
    z = plane_depths_mm(10.5, 1.0)
    assert z[-1] == 10.5 and z.size == 12
    t = build_kernel_tables(_cfg(phantom=Phantom((Slab("G4_WATER", 10.25), Slab("Skull", 5.0)))))
    assert 10.25 in t.stop_z  # a step stops at the slab face between planes
    assert t.stop_mat[np.searchsorted(t.stop_z, 10.25)] == 0
    assert t.stop_mat[np.searchsorted(t.stop_z, 11.0)] == 1


def test_invariants_full_physics(full_chunk: dict[str, np.ndarray]) -> None:
    out = full_chunk
    alive = out["alive"]
    assert 0.5 < alive.mean() < 0.95
    e = out["e_plane"][alive]
    assert np.all(np.isfinite(e)) and np.all(np.isfinite(out["x_mm"][alive])) and np.all(np.isfinite(out["y_mm"][alive]))
    assert np.all(np.diff(e, axis=1) <= 0.0)  # energy never increases along a track
    assert np.all(e[:, 0] == 230.0) and np.all(e[:, -1] > 0)
    assert np.all(np.abs(out["theta_out_rad"][alive]) < np.pi / 2)  # kept protons move forward at the exit
    codes = set(np.unique(out["nuclear"]).tolist())
    assert codes <= {NUCLEAR_NONE, NUCLEAR_ELASTIC, NUCLEAR_NONELASTIC}
    assert codes == {0, 1, 2}
    # non-elastic events that leave an exiting proton lose energy: such tracks exit below the others
    ne = alive & (out["nuclear"] == 2)
    nn = alive & (out["nuclear"] == 0)
    assert out["energy_out_MeV"][ne].mean() < out["energy_out_MeV"][nn].mean() - 10.0


def test_em_has_no_nuclear_codes_and_all_exit() -> None:
    ts = simulate(_cfg())
    assert isinstance(ts, TrackSet)
    assert ts.n_tracks == 2000 and ts.n_planes == 201
    assert np.all(ts.nuclear == 0)
    assert ts.mean_inv_beta2p2_MeV2[0] == pytest.approx(7.512e-6, rel=2e-4)  # REFERENCE.md 3 at 200 MeV
    assert np.all(np.diff(ts.mean_inv_beta2p2_MeV2) > 0)
    assert ts.meta.seed == 3 and ts.meta.physics == "em" and ts.meta.protons_simulated == 2000


def test_very_thin_phantom_gives_straight_line() -> None:
    ts = simulate(_cfg(phantom=water_phantom(1e-4), n_protons=500))
    assert ts.n_planes == 2
    assert np.max(np.abs(ts.x_mm)) < 1e-5 and np.max(np.abs(ts.y_mm)) < 1e-5
    assert np.max(np.abs(ts.theta_out_rad)) < 2e-3
    assert np.all(ts.energy_out_MeV > 199.99)


def test_vacuum_like_material_gives_no_scattering() -> None:
    ts = simulate(_cfg(phantom=Phantom((Slab("G4_Galactic", 200.0),), "vacuum"), physics="full", n_protons=500))
    assert ts.n_tracks == 500
    assert np.max(np.abs(ts.x_mm)) < 1e-9 and np.max(np.abs(ts.theta_out_rad)) < 1e-9
    np.testing.assert_allclose(ts.energy_out_MeV, 200.0, rtol=0, atol=1e-4)
    assert np.all(ts.nuclear == 0)


def test_reproducible_for_a_seed_and_independent_of_chunking() -> None:
    a = simulate(_cfg(physics="full", n_protons=1500, chunk_size=1500))
    b = simulate(_cfg(physics="full", n_protons=1500, chunk_size=400))
    c = simulate(_cfg(physics="full", n_protons=1500, chunk_size=1500, seed=4))
    for name in ("x_mm", "y_mm", "theta_out_rad", "phi_out_rad", "energy_out_MeV", "nuclear"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_allclose(a.mean_inv_beta2p2_MeV2, b.mean_inv_beta2p2_MeV2, rtol=1e-12)
    assert not np.array_equal(a.x_mm[:, -1][:100], c.x_mm[:, -1][:100])


def test_independent_of_thread_count(monkeypatch) -> None:
    cfg = _cfg(physics="full", n_protons=4000, seed=9)
    monkeypatch.setenv("PPNN_THREADS", "1")
    a = simulate(cfg)
    monkeypatch.setenv("PPNN_THREADS", "3")
    b = simulate(cfg)
    np.testing.assert_array_equal(a.x_mm, b.x_mm)
    np.testing.assert_array_equal(a.energy_out_MeV, b.energy_out_MeV)
    np.testing.assert_array_equal(a.nuclear, b.nuclear)


def test_exit_widths_match_reference_em() -> None:
    # REFERENCE.md 3: sigma_x 3.51-3.60 mm, sigma_theta 38.3-38.5 mrad (EM, 200 MeV, 200 mm water)
    ts = simulate(_cfg(n_protons=20_000, seed=11))
    sx = fit_core_gaussian(np.concatenate([ts.x_mm[:, -1], ts.y_mm[:, -1]])).sigma
    st = fit_core_gaussian(np.concatenate([ts.theta_out_rad, ts.phi_out_rad])).sigma
    assert 3.51 * 0.97 <= sx <= 3.60 * 1.03
    assert 38.3e-3 * 0.97 <= st <= 38.5e-3 * 1.03
    assert np.mean(ts.energy_out_MeV) == pytest.approx(87.3, abs=0.5)  # CSDA, I = 78 eV
    assert np.std(ts.energy_out_MeV) == pytest.approx(2.1, rel=0.12)  # Bohr, thick absorber


def test_slab_phantom_energy_follows_csda_through_each_material() -> None:
    from ppnn.physics.materials import get_material
    from ppnn.physics.stopping import csda_energy_after_MeV

    ph = slab_phantom()
    e_ref = 230.0
    for slab in ph.slabs:  # independent CSDA integration slab by slab (range tables)
        e_ref = float(csda_energy_after_MeV(e_ref, slab.thickness_mm, get_material(slab.material)))
    ts = simulate(_cfg(phantom=ph, energy_MeV=230.0, n_protons=3000))
    # straggling and scattering detours lower the mean by a few tenths of an MeV
    assert e_ref - 0.8 < float(np.mean(ts.energy_out_MeV)) < e_ref
    # bone scatters more than water: exit width above the 230 MeV water value (about 3 mm)
    assert fit_core_gaussian(ts.x_mm[:, -1]).sigma > 3.8


def test_beam_spot_and_divergence() -> None:
    ts = simulate(_cfg(phantom=water_phantom(2.0), n_protons=4000, spot_sigma_mm=3.0, divergence_sigma_rad=0.01))
    assert np.std(ts.x_mm[:, 0]) == pytest.approx(3.0, rel=0.05)
    assert np.std(ts.theta_in_rad) == pytest.approx(0.01, rel=0.05)


def test_bad_config_values() -> None:
    with pytest.raises(PhysicsConfigError, match="energy_MeV must be > 0"):
        _cfg(energy_MeV=0.0)
    with pytest.raises(PhysicsConfigError, match="physics must be 'em' or 'full'"):
        _cfg(physics="qgsp")
    with pytest.raises(PhysicsConfigError, match="n_protons must be a positive int"):
        _cfg(n_protons=0)
    with pytest.raises(PhysicsConfigError, match="plane_spacing_mm must be > 0"):
        _cfg(plane_spacing_mm=-1.0)
    with pytest.raises(PhysicsConfigError, match="spot_sigma_mm must be >= 0"):
        _cfg(spot_sigma_mm=-1.0)
    with pytest.raises(PhysicsConfigError, match=r"0 of 300 protons reached the exit plane .* too low"):
        simulate(_cfg(energy_MeV=60.0, n_protons=300))


def test_simulate_to_file_round_trip(tmp_path) -> None:
    cfg = _cfg(physics="full", n_protons=1200, chunk_size=500)
    path = simulate_to_file(cfg, tmp_path / "t.h5")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.h5"]  # no temporary left
    ts = read_trackset(path)
    ref = simulate(dataclasses.replace(cfg, chunk_size=1200))
    np.testing.assert_array_equal(ts.x_mm, ref.x_mm)
    np.testing.assert_array_equal(ts.nuclear, ref.nuclear)
    np.testing.assert_allclose(ts.mean_inv_beta2p2_MeV2, ref.mean_inv_beta2p2_MeV2, rtol=1e-12)
    assert ts.meta.protons_simulated == 1200 and ts.meta.extra["protons_kept"] == ts.n_tracks


def test_cli_simulate_and_errors(tmp_path, capsys) -> None:
    from ppnn.cli.main import main

    out = tmp_path / "w.h5"
    rc = main(["simulate", "--phantom", "water", "--thickness-mm", "50", "--energy-MeV", "150", "--physics", "em",
               "--protons", "300", "--seed", "2", "--out", str(out), "--no-progress"])  # fmt: skip
    assert rc == 0 and read_trackset(out).n_planes == 51
    assert "300 of 300 protons reached the exit" in capsys.readouterr().out
    for argv, msg in [
        (["--phantom", "bone"], "unknown phantom 'bone'"),
        (["--energy-MeV", "-5"], "energy_MeV must be > 0"),
        (["--thickness-mm", "0"], "thickness-mm must be > 0"),
        (["--physics", "hadron"], "physics must be 'em' or 'full'"),
        (["--energy-MeV", "50", "--protons", "200"], "0 of 200 protons reached the exit"),
    ]:
        rc = main(["simulate", *argv, "--out", str(tmp_path / "bad.h5"), "--no-progress"])
        assert rc == 2
        assert msg in capsys.readouterr().err
    assert not (tmp_path / "bad.h5").exists()


def test_datasets_seeds_and_cache(tmp_path, monkeypatch) -> None:
    import ppnn.sim.datasets as ds

    seeds = [c.seed for c in ds.DEFAULT_DATASETS.values()]
    assert len(set(seeds)) == 4
    tc = ds.training_config("water200_full", 1000, seed=5)
    assert tc.seed not in seeds and tc.n_protons == 1000 and tc.physics == "full"
    with pytest.raises(PhysicsConfigError, match="unknown data set"):
        ds.ensure_dataset("nope", tmp_path)
    monkeypatch.setattr(ds, "DEFAULT_DATASETS", {"tiny": _cfg(phantom=water_phantom(20.0), n_protons=200)})
    p = ds.ensure_dataset("tiny", tmp_path)
    mtime = p.stat().st_mtime_ns
    assert ds.ensure_dataset("tiny", tmp_path) == p and p.stat().st_mtime_ns == mtime  # cached
    assert read_trackset(p).n_tracks == 200
