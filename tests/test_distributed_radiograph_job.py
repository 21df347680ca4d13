"""ppnn.distributed.radiograph_job: radiograph partial sums on a LocalCluster, the same for any cluster and
chunking, equal to ppnn.imaging.radiograph.make_radiograph without cuts."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.core.errors import PPNNError
from ppnn.distributed.cluster import ClusterConfig, connect
from ppnn.distributed.radiograph_job import RadiographJob, run_radiograph
from ppnn.imaging.radiograph import RadiographConfig, make_radiograph


def test_radiograph_sums_are_cluster_independent_and_match_the_radiograph(tmp_path) -> None:
    cfg = RadiographConfig("ctp404", method="mlp", n_protons=8000, seed=3, n_sigma=0, pixel_mm=4.0,
                           field_x_mm=(-40.0, 40.0), chunk_size=8000)
    with connect(ClusterConfig(workers=2, processes=False)) as (client, _info):
        rad2, tot2, st = run_radiograph(client, cfg, tmp_path / "a", protons_per_task=1500)
    with connect(ClusterConfig(workers=1, processes=False)) as (client, _info):
        rad1, tot1, _ = run_radiograph(client, cfg, tmp_path / "b", protons_per_task=8000)
    assert st[0].n_chunks == 6
    assert (tmp_path / "a" / "radiograph.safetensors").read_bytes() == (tmp_path / "b" / "radiograph.safetensors").read_bytes()
    assert all(np.array_equal(tot1[k], tot2[k]) for k in tot1)
    ref = make_radiograph(cfg)  # one process, no cuts: the mean WEPL of every pixel
    assert np.array_equal(rad2.counts, ref.counts) and np.array_equal(rad2.profile_counts, ref.profile_counts)
    assert rad2.counts.sum() > 0.5 * ref.meta["protons_exited"]
    assert np.allclose(rad2.wepl_mm, ref.wepl_mm, rtol=1e-12, atol=0, equal_nan=True)
    assert np.allclose(rad2.profile_wepl_mm, ref.profile_wepl_mm, rtol=1e-12, atol=0, equal_nan=True)
    assert np.array_equal(rad2.wepl_true_mm, ref.wepl_true_mm)
    assert rad2.meta["protons_exited"] == ref.meta["protons_exited"]


def test_robust_cuts_are_refused() -> None:
    with pytest.raises(PPNNError, match="n_sigma must be 0"):
        RadiographJob.make(RadiographConfig("ctp404", n_protons=10), 5)


def test_cli_radiograph_on_dask_equals_the_one_process_radiograph(tmp_path) -> None:
    """``ppnn radiograph --dask-dir`` (a LocalCluster of 2 worker processes) writes the same images
    as the one-process command without cuts; with a cut it refuses in one line, exit 2, writing nothing."""
    import subprocess
    import sys

    import h5py

    common = [sys.executable, "-m", "ppnn", "radiograph", "--phantom", "ctp404", "--method", "slp", "--protons", "6000",
              "--pixel-mm", "4", "--field-x-mm", "-40", "40", "--no-progress"]
    subprocess.run([*common, "--cut-sigma", "0", "--dask-dir", str(tmp_path / "parts"), "--workers", "2",
                    "--protons-per-task", "1500", "--out", str(tmp_path / "d.h5")], check=True, capture_output=True)
    subprocess.run([*common, "--cut-sigma", "0", "--out", str(tmp_path / "s.h5")], check=True, capture_output=True)
    with h5py.File(tmp_path / "d.h5") as d, h5py.File(tmp_path / "s.h5") as s:
        assert np.array_equal(d["counts"][()], s["counts"][()]) and d["counts"][()].sum() > 2000
        assert np.allclose(d["wepl_mm"][()], s["wepl_mm"][()], rtol=1e-12, atol=0, equal_nan=True)
    assert len(list((tmp_path / "parts" / "partials").iterdir())) == 4
    r = subprocess.run([*common, "--dask-dir", str(tmp_path / "x"), "--out", str(tmp_path / "c.h5")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--cut-sigma 0" in r.stderr
    assert not (tmp_path / "c.h5").exists() and not (tmp_path / "x").exists()
