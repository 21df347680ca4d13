"""Track-set format: round trip, validation of bad files, atomic writes, chunked summary."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import tracemalloc
from pathlib import Path

import h5py
import numpy as np
import pytest

from ppnn.core.errors import TrackSetError
from ppnn.sim.synthetic import make_synthetic_trackset
from ppnn.io.trackset import (
    NUCLEAR_ELASTIC,
    NUCLEAR_NONE,
    NUCLEAR_NONELASTIC,
    TRACK_FIELDS,
    TrackSet,
    TrackSetMeta,
    TrackSetWriter,
    concat_tracksets,
    open_trackset,
    read_trackset,
    summarize_trackset,
    tracks_from_arrays,
    write_trackset,
)


def _meta(**kw) -> TrackSetMeta:
    base = dict(
        phantom={"name": "water", "slabs": [{"material": "G4_WATER", "thickness_mm": 200.0}]},
        energy_MeV=200.0,
        physics="em",
        seed=7,
        protons_simulated=1000,
        software_version="test",
        source="test",
        extra={"note": "unit test", "beam": {"spot_sigma_mm": 0.0}},
    )
    base.update(kw)
    return TrackSetMeta(**base)


@pytest.fixture
def ts() -> TrackSet:
    t = make_synthetic_trackset(300, n_planes=21, seed=3, nuclear_fraction=0.3)
    nuc = t.nuclear.copy()
    nuc[:10] = NUCLEAR_ELASTIC
    return dataclasses.replace(t, nuclear=nuc)


@pytest.fixture
def good_file(tmp_path: Path, ts: TrackSet) -> Path:
    return write_trackset(tmp_path / "good.h5", ts)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ------------------------------------------------------------------ round trip
def test_round_trip_preserves_every_field_and_metadata(good_file: Path, ts: TrackSet) -> None:
    back = read_trackset(good_file)
    for name in TRACK_FIELDS:
        np.testing.assert_array_equal(getattr(back, name), getattr(ts, name), err_msg=name)
        assert getattr(back, name).dtype == getattr(ts, name).dtype
    np.testing.assert_array_equal(back.z_mm, ts.z_mm)
    np.testing.assert_array_equal(back.mean_inv_beta2p2_MeV2, ts.mean_inv_beta2p2_MeV2)
    assert back.meta == ts.meta
    assert back.x_mm.dtype == np.float32 and back.nuclear.dtype == np.int8
    with h5py.File(good_file, "r") as f:
        assert f.attrs["format"] == "ppnn-trackset" and int(f.attrs["format_version"]) == 1
        assert f["x_mm"].attrs["units"] == "mm" and f["theta_in_rad"].attrs["units"] == "rad"
        assert f["energy_out_MeV"].attrs["units"] == "MeV"


def test_seed_none_and_empty_extra_round_trip(tmp_path: Path, ts: TrackSet) -> None:
    t = dataclasses.replace(ts, meta=_meta(seed=None, extra={}), mean_inv_beta2p2_MeV2=None)
    back = read_trackset(write_trackset(tmp_path / "s.h5", t))
    assert back.meta.seed is None and back.meta.extra == {}
    assert back.mean_inv_beta2p2_MeV2 is None


def test_rows_selection_matches_in_memory_subset(good_file: Path, ts: TrackSet) -> None:
    idx = np.array([250, 3, 3, 17, 0, 299, 120])
    np.testing.assert_array_equal(read_trackset(good_file, rows=idx).x_mm, ts.x_mm[idx])
    np.testing.assert_array_equal(read_trackset(good_file, rows=slice(10, 40, 3)).y_mm, ts.y_mm[10:40:3])
    mask = ts.energy_out_MeV > np.median(ts.energy_out_MeV)
    sub = read_trackset(good_file, rows=mask)
    np.testing.assert_array_equal(sub.energy_out_MeV, ts.energy_out_MeV[mask])
    np.testing.assert_array_equal(sub.nuclear, ts.subset(mask).nuclear)


def test_writer_chunks_equal_concat_and_meta_updates(tmp_path: Path, ts: TrackSet) -> None:
    parts = [ts.subset(slice(0, 100)), ts.subset(slice(100, 101)), ts.subset(slice(101, 300))]
    path = tmp_path / "chunked.h5"
    with TrackSetWriter(path, ts.z_mm, _meta(protons_simulated=0)) as w:
        for p in parts:
            w.append(p.fields())  # mappings are accepted too
        w.close({"protons_simulated": 500, "extra": {"runtime_s": 1.5}}, mean_inv_beta2p2_MeV2=ts.mean_inv_beta2p2_MeV2)
    back = read_trackset(path)
    np.testing.assert_array_equal(back.x_mm, ts.x_mm)
    assert back.meta.protons_simulated == 500
    assert back.meta.extra["runtime_s"] == 1.5 and back.meta.extra["note"] == "unit test"
    cat = concat_tracksets([dataclasses.replace(p, meta=_meta(protons_simulated=100)) for p in parts])
    assert cat.meta.protons_simulated == 300
    np.testing.assert_array_equal(cat.theta_out_rad, ts.theta_out_rad)


def test_concat_refuses_other_geometry(ts: TrackSet) -> None:
    other = make_synthetic_trackset(5, n_planes=11, seed=1)
    with pytest.raises(TrackSetError, match="z_mm"):
        concat_tracksets([ts, other])


def test_tracks_from_arrays_angles_from_end_segments() -> None:
    z = np.array([0.0, 1.0, 2.0, 4.0])
    x = np.array([[0.0, 0.01, 0.03, 0.09], [1.0, 0.98, 0.97, 0.97]])
    t = tracks_from_arrays(z, x, -x, energy_in_MeV=200.0, energy_out_MeV=[190.0, 191.0], meta=_meta())
    np.testing.assert_allclose(t.theta_in_rad, np.arctan([0.01, -0.02]), rtol=1e-6)
    np.testing.assert_allclose(t.theta_out_rad, np.arctan([0.03, 0.0]), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(t.phi_out_rad, -t.theta_out_rad, atol=1e-7)
    assert (t.nuclear == NUCLEAR_NONE).all()


# ------------------------------------------------------------------ constructor validation
@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"x_mm": np.zeros((300, 20))}, r"x_mm has shape \(300, 20\) but z_mm has 21 planes"),
        ({"theta_out_rad": np.zeros(299)}, "theta_out_rad has 299 rows"),
        ({"theta_in_rad": np.full(300, 5.0)}, "degrees"),
        ({"energy_out_MeV": np.full(300, -1.0)}, "negative energy"),
        ({"nuclear": np.full(300, 7, np.int8)}, "unknown code 7"),
        ({"nuclear": np.zeros(300, np.float32)}, "integer"),
        ({"z_mm": np.linspace(1, 200, 21)}, "start at 0"),
        ({"z_mm": np.r_[0.0, 2.0, 1.0, np.linspace(3, 200, 18)]}, "strictly increasing"),
        ({"mean_inv_beta2p2_MeV2": np.ones(5)}, "mean_inv_beta2p2_MeV2 must have shape"),
    ],
)
def test_trackset_constructor_rejects(ts: TrackSet, change: dict, match: str) -> None:
    with pytest.raises(TrackSetError, match=match):
        dataclasses.replace(ts, **change)


def test_trackset_constructor_rejects_nan(ts: TrackSet) -> None:
    y = ts.y_mm.copy()
    y[42, 5] = np.nan
    with pytest.raises(TrackSetError, match=r"y_mm contains NaN or inf \(row 42\)"):
        dataclasses.replace(ts, y_mm=y)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("energy_MeV", -5.0, "energy_MeV"),
        ("protons_simulated", -1, "protons_simulated"),
        ("seed", 1.5, "seed"),
        ("extra", {"bad": object()}, "JSON"),
    ],
)
def test_meta_rejects(field: str, value, match: str) -> None:
    with pytest.raises(TrackSetError, match=match):
        _meta(**{field: value})


# ------------------------------------------------------------------ bad files
def test_truncated_file(good_file: Path) -> None:
    data = good_file.read_bytes()
    bad = good_file.with_name("trunc.h5")
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(TrackSetError, match=r"trunc\.h5.*(truncated|not HDF5)"):
        read_trackset(bad)


def test_text_file_and_missing_file(tmp_path: Path) -> None:
    txt = tmp_path / "notes.h5"
    txt.write_text("x,y\n1,2\n")
    with pytest.raises(TrackSetError, match="not a readable HDF5"):
        read_trackset(txt)
    with pytest.raises(TrackSetError, match="no such file"):
        read_trackset(tmp_path / "absent.h5")


def _edit(path: Path, fn) -> Path:
    with h5py.File(path, "r+") as f:
        fn(f)
    return path


def _replace_dataset(name: str, data, units: str | None = "mm"):
    def fn(f):
        del f[name]
        f[name] = data
        if units is not None:
            f[name].attrs["units"] = units

    return fn


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda f: f.__delitem__("energy_out_MeV"), "dataset 'energy_out_MeV' is missing"),
        (_replace_dataset("x_mm", np.zeros((300, 20), np.float32)), r"'x_mm' has shape \(300, 20\), expected"),
        (_replace_dataset("phi_in_rad", np.zeros(12, np.float32), "rad"), r"'phi_in_rad' has shape \(12,\)"),
        (_replace_dataset("y_mm", np.zeros((300, 21), np.int32)), "'y_mm' has dtype int32"),
        (_replace_dataset("x_mm", np.zeros((300, 21), np.float32), "cm"), "'x_mm' has units 'cm', expected 'mm'"),
        (_replace_dataset("x_mm", np.zeros((300, 21), np.float32), None), "'x_mm' has no 'units'"),
        (_replace_dataset("z_mm", np.linspace(0, 200, 21)[::-1].copy()), "z_mm must start at 0"),
        (lambda f: f.attrs.__delitem__("energy_MeV"), "file attribute 'energy_MeV' is missing"),
        (lambda f: f.attrs.__setitem__("phantom", "{not json"), "'phantom' is not valid JSON"),
        (lambda f: f.attrs.__setitem__("format", "something-else"), "not a ppnn track-set file"),
    ],
)
def test_bad_file_structure(good_file: Path, edit, match: str) -> None:
    _edit(good_file, edit)
    with pytest.raises(TrackSetError, match=match):
        read_trackset(good_file)


def _set_values(name: str, row: int, value: float):
    def fn(f):
        a = f[name][()]
        a[row] = value
        f[name][...] = a

    return fn


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (_set_values("x_mm", 123, np.nan), r"x_mm contains NaN or inf \(row 123\)"),
        (_set_values("energy_in_MeV", 7, np.inf), r"energy_in_MeV contains NaN or inf \(row 7\)"),
        (_set_values("theta_out_rad", 4, 2.2), "look like degrees"),
        (_set_values("energy_out_MeV", 9, -3.0), "negative energy"),
        (_set_values("nuclear", 2, 9), "unknown code 9"),
    ],
)
def test_bad_file_values(good_file: Path, edit, match: str) -> None:
    _edit(good_file, edit)
    with pytest.raises(TrackSetError, match=match):
        read_trackset(good_file)
    with pytest.raises(TrackSetError, match=match), open_trackset(good_file) as r:  # lazy: raised by the chunk
        for _ in r.iter_chunks(chunk_size=64):
            pass
    with pytest.raises(TrackSetError, match=match), open_trackset(good_file) as r:  # the same with reused buffers
        for _ in r.iter_chunks(chunk_size=64, reuse=True):
            pass


def test_reused_chunk_buffers_give_the_same_blocks(good_file: Path, ts: TrackSet) -> None:
    """``reuse=True``: the values of ``reuse=False`` block by block, in one buffer per field."""
    fields = ["x_mm", "theta_out_rad", "nuclear"]
    with open_trackset(good_file) as r:
        fresh = [{k: v.copy() for k, v in c.items()} for c in r.iter_chunks(chunk_size=70, fields=fields)]
        addresses = set()
        for want, got in zip(fresh, r.iter_chunks(chunk_size=70, fields=fields, reuse=True), strict=True):
            for k in fields:
                assert got[k].dtype == want[k].dtype and np.array_equal(got[k], want[k])
            addresses.add(got["x_mm"].__array_interface__["data"][0])
    assert len(fresh) > 2 and len(addresses) == 1  # every block in the same memory
    assert np.array_equal(np.concatenate([c["x_mm"] for c in fresh]), ts.x_mm)


def test_plane_columns_are_the_array_columns(good_file: Path, ts: TrackSet) -> None:
    from ppnn.reco.pipeline import plane_columns

    with open_trackset(good_file) as r:
        got = r.read_plane_columns("y_mm", (0, -1, 3))
        assert got.shape == (ts.n_tracks, 3) and np.array_equal(got, ts.y_mm[:, [0, -1, 3]])
        assert np.array_equal(plane_columns(r, "x_mm", (0, -1)), plane_columns(ts, "x_mm", (0, -1)))
        with pytest.raises(TrackSetError, match="not a per-plane field"):
            r.read_plane_columns("energy_out_MeV", (0,))


def test_plane_columns_are_validated(good_file: Path) -> None:
    _edit(good_file, _set_values("x_mm", 5, np.nan))
    with open_trackset(good_file) as r, pytest.raises(TrackSetError, match=r"x_mm contains NaN or inf \(row 5\)"):
        r.read_plane_columns("x_mm", (0, -1))


# ------------------------------------------------------------------ atomic writes
def test_failed_writer_keeps_existing_file(good_file: Path, ts: TrackSet) -> None:
    before = _sha(good_file)
    with pytest.raises(RuntimeError, match="boom"), TrackSetWriter(good_file, ts.z_mm, ts.meta) as w:
        w.append(ts.subset(slice(0, 50)))
        raise RuntimeError("boom")
    assert _sha(good_file) == before
    assert sorted(p.name for p in good_file.parent.iterdir()) == ["good.h5"]  # no temp left
    assert read_trackset(good_file).n_tracks == 300


def test_failed_write_trackset_keeps_existing_file(good_file: Path, ts: TrackSet, monkeypatch) -> None:
    before = _sha(good_file)

    def disk_full(self, *args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(h5py.Dataset, "__setitem__", disk_full)
    with pytest.raises(OSError, match="No space left"):
        write_trackset(good_file, ts.subset(slice(0, 10)))
    monkeypatch.undo()
    assert _sha(good_file) == before
    assert sorted(p.name for p in good_file.parent.iterdir()) == ["good.h5"]
    write_trackset(good_file, ts.subset(slice(0, 10)))  # a successful write does replace it
    assert read_trackset(good_file).n_tracks == 10


def test_bad_chunk_is_refused_and_writer_can_abort(tmp_path: Path, ts: TrackSet) -> None:
    path = tmp_path / "x.h5"
    with pytest.raises(TrackSetError, match="appended chunk: field 'nuclear' is missing"):
        with TrackSetWriter(path, ts.z_mm, ts.meta) as w:
            fields = ts.fields()
            del fields["nuclear"]
            w.append(fields)
    assert not path.exists() and list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ summary
def test_summary_matches_numpy(good_file: Path, ts: TrackSet) -> None:
    s = summarize_trackset(good_file, chunk_size=37)  # many uneven chunks
    assert s["n_tracks"] == 300 and s["n_planes"] == 21 and s["thickness_mm"] == 200.0
    e = ts.energy_out_MeV.astype(np.float64)
    assert s["energy_out_MeV"]["mean"] == pytest.approx(e.mean(), rel=1e-12)
    assert s["energy_out_MeV"]["std"] == pytest.approx(e.std(), rel=1e-10)
    assert s["energy_out_MeV"]["min"] == pytest.approx(e.min())
    assert s["x_out_mm"]["std"] == pytest.approx(ts.x_mm[:, -1].astype(np.float64).std(), rel=1e-10)
    counts = np.bincount(ts.nuclear, minlength=3)
    assert s["nuclear_counts"] == {"none": counts[0], "elastic": counts[1], "nonelastic": counts[2]}
    assert s["nuclear_fractions"]["nonelastic"] == pytest.approx(counts[2] / 300)
    assert s["fraction_kept"] == pytest.approx(300 / ts.meta.protons_simulated)


def test_summary_of_200k_tracks_is_chunked(tmp_path: Path) -> None:
    n, p, chunk = 200_000, 51, 20_000
    z = np.linspace(0.0, 200.0, p)
    rng = np.random.default_rng(0)
    path = tmp_path / "big.h5"
    e_sum = 0.0
    with TrackSetWriter(path, z, _meta(protons_simulated=n)) as w:
        for _ in range(n // chunk):
            e_out = rng.uniform(80, 90, chunk).astype(np.float32)
            e_sum += e_out.astype(np.float64).sum()
            x = rng.normal(0, 3.5, (chunk, p)).astype(np.float32)
            zero = np.zeros(chunk, np.float32)
            w.append(
                dict(x_mm=x, y_mm=x, theta_in_rad=zero, theta_out_rad=zero, phi_in_rad=zero, phi_out_rad=zero,
                     energy_in_MeV=zero + 200, energy_out_MeV=e_out, nuclear=np.zeros(chunk, np.int8))
            )
    positions_bytes = 2 * n * p * 4  # x_mm + y_mm in float32: 81.6 MB
    with open_trackset(path) as r:
        sizes = [len(c["energy_out_MeV"]) for c in r.iter_chunks(chunk_size=60_000, fields=["energy_out_MeV"])]
    assert sizes == [60_000, 60_000, 60_000, 20_000]
    tracemalloc.start()
    try:
        s = summarize_trackset(path, chunk_size=50_000)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert s["n_tracks"] == n
    assert s["energy_out_MeV"]["mean"] == pytest.approx(e_sum / n, rel=1e-9)
    assert peak < positions_bytes / 10, f"summary peaked at {peak / 1e6:.1f} MB"


# ------------------------------------------------------------------ synthetic fixture
def test_synthetic_spread_matches_reference_mcs() -> None:
    t = make_synthetic_trackset(20_000, seed=11)
    # REFERENCE.md sec. 3: sigma_theta 38.3-38.5 mrad, sigma_x 3.5-3.6 mm, correlation ~0.80
    assert t.theta_out_rad.std() == pytest.approx(0.0384, rel=0.04)
    assert t.x_mm[:, -1].std() == pytest.approx(3.55, rel=0.04)
    assert np.corrcoef(t.x_mm[:, -1], t.theta_out_rad)[0, 1] == pytest.approx(0.80, abs=0.03)
    # REFERENCE.md sec. 1: CSDA mean exit energy 86.5-87.3 MeV; sec. 3: 1/(beta^2 p^2) at 200 MeV
    assert t.energy_out_MeV.mean() == pytest.approx(87.0, abs=1.0)
    assert t.mean_inv_beta2p2_MeV2[0] == pytest.approx(7.512e-6, rel=1e-3)
    assert np.all(np.diff(t.mean_inv_beta2p2_MeV2) > 0)
    np.testing.assert_array_equal(make_synthetic_trackset(50, seed=11).x_mm, make_synthetic_trackset(50, seed=11).x_mm)


def test_synthetic_nuclear_tracks_are_marked_and_wider() -> None:
    t = make_synthetic_trackset(5_000, seed=2, nuclear_fraction=0.2)
    nuc = t.nuclear == NUCLEAR_NONELASTIC
    assert abs(nuc.mean() - 0.2) < 0.03
    assert t.theta_out_rad[nuc].std() > 1.3 * t.theta_out_rad[~nuc].std()
    assert t.energy_out_MeV[nuc].mean() < t.energy_out_MeV[~nuc].mean() - 10
    assert math.isclose(t.z_mm[-1], 200.0)


def test_written_file_has_normal_permissions(good_file: Path) -> None:
    import os

    umask = os.umask(0)
    os.umask(umask)
    assert good_file.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0o600
