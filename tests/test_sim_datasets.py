"""Default data sets: the cache is keyed on the configuration and on the physics fingerprint."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

import ppnn.sim.datasets as ds
from ppnn.io.trackset import open_trackset
from ppnn.sim.phantom import water_phantom
from ppnn.sim.transport import SimulationConfig


@pytest.fixture
def tiny(monkeypatch):
    """A 200-proton, 20 mm water set standing in for the default sets (about 0.1 s to simulate)."""
    monkeypatch.setattr(ds, "DEFAULT_DATASETS", {"tiny": SimulationConfig(water_phantom(20.0), 200.0, "em", 200, 7)})
    return "tiny"


def test_physics_fingerprint_hashes_the_physics_sources(tmp_path, monkeypatch):
    fp = ds.physics_fingerprint()
    assert len(fp) == 16 and int(fp, 16) >= 0
    assert ds.physics_fingerprint() == fp  # memoised: the code that runs is the code imported
    # the files it covers: physics code, tables, kernel and transport
    package = Path(ds.__file__).resolve().parents[1]
    files = {f.relative_to(package).as_posix() for pattern in ds.PHYSICS_SOURCES for f in package.glob(pattern)}
    assert {"physics/stopping.py", "physics/data/pstar_water.csv", "sim/_kernel.py", "sim/transport.py"} <= files
    # a copy of the sources with one byte changed in a table hashes differently
    copy = tmp_path / "ppnn"
    for rel in files:
        (copy / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(package / rel, copy / rel)
    monkeypatch.setattr(ds, "_PACKAGE", copy)
    ds.physics_fingerprint.cache_clear()
    try:
        assert ds.physics_fingerprint() == fp
        table = copy / "physics/data/pstar_water.csv"
        table.write_bytes(table.read_bytes() + b"\n")
        ds.physics_fingerprint.cache_clear()
        assert ds.physics_fingerprint() != fp
    finally:
        ds.physics_fingerprint.cache_clear()


def test_cached_set_is_reused_only_with_the_same_physics(tmp_path, tiny, monkeypatch):
    path = ds.ensure_dataset(tiny, tmp_path)
    with open_trackset(path) as r:
        assert r.meta.extra["physics_fingerprint"] == ds.physics_fingerprint()
    mtime = path.stat().st_mtime_ns
    assert ds.ensure_dataset(tiny, tmp_path) == path and path.stat().st_mtime_ns == mtime  # cached
    assert ds.dataset_is_current(path, ds.dataset_config(tiny))
    # a physics fix: another fingerprint makes the cached file stale, and it is simulated again
    monkeypatch.setattr(ds, "physics_fingerprint", lambda: "0123456789abcdef")
    assert not ds.dataset_is_current(path, ds.dataset_config(tiny))
    again = ds.ensure_dataset(tiny, tmp_path)
    assert again == path and path.stat().st_mtime_ns != mtime
    with open_trackset(path) as r:
        assert r.meta.extra["physics_fingerprint"] == "0123456789abcdef"


def test_size_tagged_sets_and_unreadable_files(tmp_path, tiny):
    small = ds.ensure_dataset(tiny, tmp_path, n_protons=100)
    assert small.name == "tiny-n100.h5" and small == ds.dataset_path(tiny, tmp_path, 100)
    with open_trackset(small) as r:
        assert r.meta.protons_simulated == 100
    assert not ds.dataset_is_current(small, ds.dataset_config(tiny))  # another size is another set
    junk = tmp_path / "tiny.h5"
    junk.write_bytes(b"not HDF5")
    assert not ds.dataset_is_current(junk, ds.dataset_config(tiny))
    assert not ds.dataset_is_current(tmp_path / "absent.h5", ds.dataset_config(tiny))
    assert ds.dataset_is_current(ds.ensure_dataset(tiny, tmp_path), ds.dataset_config(tiny))  # replaced
