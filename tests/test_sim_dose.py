"""Energy deposit and dose of the voxel transport (ppnn.sim.dose, the kernel's dose scoring)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from ppnn.core.constants import JOULE_PER_MeV
from ppnn.imaging.ct import CTConfig, make_ct, read_ct, write_ct
from ppnn.physics.materials import get_material
from ppnn.physics.stopping import bethe_mass_stopping_MeV_cm2_g, csda_energy_after_MeV
from ppnn.sim.dose import DoseTally, dose_mGy, slab_y_extent_mm, voxel_mass_kg
from ppnn.sim.voxel_phantom import VoxelPhantom
from ppnn.sim.voxel_transport import VoxelSimulationConfig, run_voxel_chunk, voxel_tables

WATER = "G4_WATER"


def _slab(thickness_mm: float = 50.0) -> VoxelPhantom:
    return VoxelPhantom("water-slab", thickness_mm, 1.0, WATER, x_range_mm=(-30.0, 30.0))


def _field(n: int, seed: int = 3, thickness_mm: float = 50.0, physics: str = "full") -> VoxelSimulationConfig:
    return VoxelSimulationConfig(_slab(thickness_mm), 200.0, physics, n, seed, beam="field", field_x_mm=(-10.0, 10.0),
                                 field_y_mm=(0.0, 0.0), plane_spacing_mm=thickness_mm)


def _run(cfg: VoxelSimulationConfig, index0: int = 0, n: int | None = None) -> tuple[DoseTally, dict]:
    tables = voxel_tables(cfg)
    tally = DoseTally(tables.grid, keep_per_proton=True)
    out = run_voxel_chunk(cfg, tables, index0, cfg.n_protons if n is None else n, dose=tally)
    return tally, out


def test_energy_balance_per_proton_and_over_the_run() -> None:
    # 200 MeV into 250 mm of water: most protons stop, some undergo nuclear events, some exit
    cfg = _field(3000, thickness_mm=250.0)
    tally, out = _run(cfg)
    rows = np.concatenate(tally.per_proton)
    e_in, dep, outside, sec, e_exit = rows.T
    np.testing.assert_allclose(e_in, 200.0)
    residual = e_in - dep - outside - sec - e_exit
    assert np.abs(residual).max() < 1e-9  # MeV, per proton
    assert abs(tally.balance_residual()) < 1e-12
    b = tally.balance
    assert 0.05 < b["secondaries_MeV"] / b["entrance_MeV"] < 0.25  # non-elastic and p-p secondaries leave
    # protons turned by nuclear events leave the 60 mm wide grid sideways (measured 1.3 %)
    assert 0.005 < b["outside_MeV"] / b["entrance_MeV"] < 0.03
    # the exit energies are the kernel's, the grid holds the deposits (integer quanta of 6e-8 MeV)
    np.testing.assert_allclose(e_exit[out["alive"]], out["energy_out_MeV"][out["alive"]], rtol=1e-6)
    assert tally.energy_MeV.sum() == pytest.approx(b["deposited_MeV"], rel=1e-9)


def test_entrance_dose_of_a_uniform_field_is_fluence_times_mass_stopping_power() -> None:
    cfg = _field(20_000)
    tally, out = _run(cfg)
    g = tally.grid
    ly = slab_y_extent_mm(g, cfg.field_y_mm)
    assert ly == 1.0  # a field that is a line in y: one voxel edge
    dose = dose_mGy(tally.energy_MeV, voxel_mass_kg(g, ly))[:, 0, :]  # (z, x)
    x = g.axis_centres_mm("x")
    entrance = dose[:5, np.abs(x) < 5.0].mean()  # first 5 mm, central 10 mm of the 20 mm field
    n_central = int((np.abs(out["x_mm"][:, 0]) < 5.0).sum())  # protons entering the central 10 mm
    fluence_per_cm2 = n_central / (10.0 * ly) * 100.0
    s_rho = float(bethe_mass_stopping_MeV_cm2_g(200.0, get_material(WATER)))
    estimate = fluence_per_cm2 * s_rho * JOULE_PER_MeV * 1e3 * 1e3  # MeV/g -> J/kg -> mGy
    assert entrance == pytest.approx(estimate, rel=0.05)
    # measured +0.8 % (0.07282 vs 0.07225 mGy): S rises by 0.3 % over the 2.5 mm mean depth


def test_dose_is_proportional_to_the_protons_and_additive() -> None:
    cfg1, cfg2 = _field(2000), _field(4000)
    t1, _ = _run(cfg1)
    t2, _ = _run(cfg2)
    assert t2.balance["deposited_MeV"] / t1.balance["deposited_MeV"] == pytest.approx(2.0, rel=0.02)
    # the 4000-proton run is the first 2000 and the next 2000 (per-proton streams, integer sums)
    rest, _ = _run(cfg2, index0=2000, n=2000)
    np.testing.assert_array_equal(t2.energy_q, t1.energy_q + rest.energy_q)


def test_dose_bytes_do_not_depend_on_the_threads(monkeypatch) -> None:
    cfg = _field(4000, seed=7)
    res = []
    for threads in ("1", "2"):
        monkeypatch.setenv("PPNN_THREADS", threads)
        tally, out = _run(cfg)
        res.append((tally.energy_q.tobytes(), np.concatenate(tally.per_proton).tobytes(), out["energy_out_MeV"]))
    assert res[0][0] == res[1][0] and res[0][1] == res[1][1]
    np.testing.assert_array_equal(res[0][2], res[1][2])


def test_ct_dose_map_and_attributes(tmp_path) -> None:
    cfg = CTConfig("ctp404", "slp", n_protons=24_000, n_angles=12, seed=2, physics="full", pixel_mm=2.0,
                   sart_iterations=1)  # fmt: skip
    ct = make_ct(cfg)
    assert ct.dose_mGy.shape == ct.rsp.shape
    # centre (100 mm deep at every angle): fluence of all angles x S/rho at the centre's energy
    half = cfg.n_u * cfg.pixel_mm / 2
    fluence_per_cm2 = cfg.n_protons / (2 * half * cfg.pixel_mm) * 100.0  # the slice: a slab one pixel high
    e_c = float(csda_energy_after_MeV(200.0, 100.0, get_material(WATER)))
    estimate = fluence_per_cm2 * float(bethe_mass_stopping_MeV_cm2_g(e_c, get_material(WATER))) * JOULE_PER_MeV * 1e6
    assert ct.meta["dose_center_mGy"] == pytest.approx(estimate, rel=0.1)
    assert ct.meta["dose_mean_mGy"] == pytest.approx(float(ct.dose_mGy.mean()), rel=1e-12)  # no air
    back = read_ct(write_ct(tmp_path / "ct.h5", ct))
    np.testing.assert_array_equal(back.dose_mGy, ct.dose_mGy)
    with h5py.File(tmp_path / "ct.h5") as f:
        assert f.attrs["dose_mean_mGy"] == ct.meta["dose_mean_mGy"]
        assert f["dose_mGy"].attrs["units"] == "mGy"
