"""Track-set format version 2: per-track run, event and projection angle; sets without interior truth.

Files written before (version 1) still read unchanged; a file using nothing of version 2 is still
written as version 1.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import h5py
import numpy as np
import pytest

from ppnn.core.errors import TrackSetError
from ppnn.io.trackset import (
    TrackSetWriter,
    concat_tracksets,
    open_trackset,
    read_trackset,
    require_interior_truth,
    summarize_trackset,
    write_trackset,
)
from ppnn.sim.synthetic import make_synthetic_trackset


@pytest.fixture
def ts():
    return make_synthetic_trackset(300, n_planes=11, thickness_mm=100.0, seed=2)


def _scan(ts, *, interior_truth: bool = False):
    run = (np.arange(ts.n_tracks) // 100).astype(np.int32)
    return dataclasses.replace(ts, run_id=run, event_id=np.arange(ts.n_tracks) % 100,
                               angle_rad=np.deg2rad(0.5 * run), meta=dataclasses.replace(ts.meta, interior_truth=interior_truth))


def test_round_trip_of_the_optional_fields(tmp_path: Path, ts) -> None:
    scan = _scan(ts)
    path = write_trackset(tmp_path / "scan.h5", scan)
    back = read_trackset(path)
    np.testing.assert_array_equal(back.run_id, scan.run_id)
    np.testing.assert_array_equal(back.event_id, scan.event_id)
    np.testing.assert_array_equal(back.angle_rad, scan.angle_rad)
    assert back.run_id.dtype == np.int32 and back.event_id.dtype == np.int64 and back.angle_rad.dtype == np.float32
    assert back.meta.interior_truth is False and not back.has_interior_truth
    with h5py.File(path) as f:
        assert int(f.attrs["format_version"]) == 2 and int(f.attrs["interior_truth"]) == 0
        assert f["run_id"].attrs["units"] == "1" and f["angle_rad"].attrs["units"] == "rad"
    with open_trackset(path) as r:
        assert {"run_id", "event_id", "angle_rad"} <= set(r.optional_fields)
        block = next(r.iter_chunks(50, ["run_id", "x_mm"]))
        np.testing.assert_array_equal(block["run_id"], scan.run_id[:50])
    sub = back.subset(back.run_id == 2)
    assert sub.n_tracks == 100 and np.all(sub.run_id == 2)
    s = summarize_trackset(path)
    assert s["n_runs"] == 3 and s["interior_truth"] is False


def test_files_without_version_2_features_stay_version_1(tmp_path: Path, ts) -> None:
    path = write_trackset(tmp_path / "plain.h5", ts)
    with h5py.File(path) as f:
        assert int(f.attrs["format_version"]) == 1 and "interior_truth" not in f.attrs and "run_id" not in f
    back = read_trackset(path)
    assert back.run_id is None and back.meta.interior_truth is True and back.has_interior_truth
    assert summarize_trackset(path)["n_runs"] is None


def test_a_version_1_file_written_by_hand_reads(tmp_path: Path, ts) -> None:
    """The layout of docs/format.md version 1 written with plain h5py (no ppnn writer involved)."""
    path = tmp_path / "v1.h5"
    with h5py.File(path, "w") as f:
        for k in ("z_mm", "x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad",
                  "energy_in_MeV", "energy_out_MeV", "nuclear"):
            d = f.create_dataset(k, data=getattr(ts, k))
            d.attrs["units"] = {"z_mm": "mm", "x_mm": "mm", "y_mm": "mm", "nuclear": "1",
                                "energy_in_MeV": "MeV", "energy_out_MeV": "MeV"}.get(k, "rad")
        for k, v in ts.meta.to_attrs().items():
            f.attrs[k] = v
    back = read_trackset(path)
    np.testing.assert_array_equal(back.x_mm, ts.x_mm)
    assert back.meta.interior_truth and back.optional_fields() == {}


def test_optional_fields_are_checked(ts) -> None:
    with pytest.raises(TrackSetError, match=r"run_id must have shape \(300,\)"):
        dataclasses.replace(ts, run_id=np.zeros(3, np.int32))
    with pytest.raises(TrackSetError, match="run_id has a negative value -1 at row 0"):
        dataclasses.replace(ts, run_id=np.full(300, -1))
    with pytest.raises(TrackSetError, match="angle_rad contains NaN"):
        dataclasses.replace(ts, angle_rad=np.full(300, np.nan))
    with pytest.raises(TrackSetError, match="interior_truth must be a bool"):
        dataclasses.replace(ts.meta, interior_truth="no")


def test_writer_and_concat_need_the_same_optional_fields(tmp_path: Path, ts) -> None:
    scan = _scan(ts, interior_truth=True)
    with pytest.raises(TrackSetError, match=r"has optional fields \[\], the first chunk had \['run_id', 'event_id', 'angle_rad'\]"):
        with TrackSetWriter(tmp_path / "w.h5", ts.z_mm, ts.meta) as w:
            w.append(scan.subset(slice(0, 100)))
            w.append(ts.subset(slice(100, 200)))
    assert not (tmp_path / "w.h5").exists()
    with TrackSetWriter(tmp_path / "w.h5", ts.z_mm, ts.meta) as w:
        w.append(scan.subset(slice(0, 100)))
        w.append({**scan.subset(slice(100, 300)).fields(), **scan.subset(slice(100, 300)).optional_fields()})
    np.testing.assert_array_equal(read_trackset(tmp_path / "w.h5").angle_rad, scan.angle_rad)
    both = concat_tracksets([scan, scan])
    assert both.run_id.size == 600
    with pytest.raises(TrackSetError, match=r"optional field 'run_id' is in parts \[0\] but not in the others"):
        concat_tracksets([scan, ts])
    with pytest.raises(TrackSetError, match="part 1 has interior_truth=False"):
        concat_tracksets([scan, _scan(ts)])


def test_require_interior_truth_is_one_line(tmp_path: Path, ts) -> None:
    require_interior_truth(ts, "evaluate")  # truth: nothing happens
    path = write_trackset(tmp_path / "scan.h5", _scan(ts))
    with open_trackset(path) as r, pytest.raises(TrackSetError) as info:
        require_interior_truth(r, "evaluate (RMSE against the true path)")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path))
    assert "evaluate (RMSE against the true path) needs the true path between the planes" in msg
    assert "--depth-step-mm" in msg


def test_writer_skips_zero_width_hits_of_a_scanner_without_planes(tmp_path: Path, ts) -> None:
    """A scanner with only an energy detector yields (N, 0) tracker hits: the chunked writer
    stores the track set without them (HDF5 cannot chunk a zero-width dataset)."""
    with TrackSetWriter(tmp_path / "w.h5", ts.z_mm, ts.meta) as w:
        for rows in (slice(0, 100), slice(100, 300)):
            part = ts.subset(rows)
            empty = np.zeros((part.n_tracks, 0), dtype=np.float32)
            w.append({**part.fields(), "x_hits_mm": empty, "y_hits_mm": empty})
    back = read_trackset(tmp_path / "w.h5")
    assert back.n_tracks == 300
    np.testing.assert_array_equal(back.x_mm, ts.x_mm[:300])
    with h5py.File(tmp_path / "w.h5", "r") as f:
        assert "x_hits_mm" not in f and "y_hits_mm" not in f
