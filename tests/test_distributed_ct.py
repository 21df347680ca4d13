"""ppnn.distributed.ct_job: the CT slice on a real Dask LocalCluster is the bytes of the one-process scan
(make_ct_multi), for 1 and 2 workers, any angles per task, a resumed run and any arrival order; the CLI's
--dask-dir, --workers and --scheduler."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from ppnn.cli.main import main
from ppnn.core.errors import PPNNError
from ppnn.distributed import cluster as cluster_module
from ppnn.distributed.cluster import ClusterConfig, connect
from ppnn.distributed.ct_job import CTJob, angles_of_partial, run_ct, run_volume
from ppnn.distributed.partials import load_partial
from ppnn.imaging.ct import CTConfig, CTReduction, make_ct_multi
from ppnn.sim.dose import DoseTally

METHODS = ["slp", "mlp"]
CFG = CTConfig("ctp404", n_protons=20_000, n_angles=8, seed=5, pixel_mm=2.0, field_half_mm=60.0, chunk_size=1500)
IMAGES = ("rsp", "sinogram_central", "dose_mGy", "rsp_true")


def _arrays(ct) -> dict[str, bytes]:
    return {**{k: getattr(ct, k).tobytes() for k in IMAGES}, **{k: v.tobytes() for k, v in ct.extra.items()}}


def _untimed(meta: dict) -> dict:
    return {k: v for k, v in meta.items() if not k.endswith("_time_s") and k != "dask"}


def test_ct_on_dask_is_the_bytes_of_the_one_process_scan(tmp_path) -> None:
    ref = make_ct_multi(CFG, METHODS)
    with connect(ClusterConfig(workers=2, processes=False)) as (client, _info):
        two, st2 = run_ct(client, CFG, METHODS, tmp_path / "a", angles_per_task=3)
    with connect(ClusterConfig(workers=1, processes=False)) as (client, _info):
        one, st1 = run_ct(client, CFG, METHODS, tmp_path / "b", angles_per_task=8)
    assert (st2[0].n_chunks, st2[0].computed, st1[0].n_chunks) == (3, 3, 1)
    assert len(list((tmp_path / "a" / "partials").glob("chunk-*.safetensors"))) == 3
    for m in METHODS:
        assert _arrays(two[m]) == _arrays(ref[m]) == _arrays(one[m])
        assert _untimed(two[m].meta) == _untimed(ref[m].meta) == _untimed(one[m].meta)
        assert two[m].meta["dask"] == {"tasks": 3, "angles_per_task": 3, "reused_tasks": 0}
    # the scan is not degenerate: most protons kept, the methods' images differ, the water near RSP 1
    assert 0.6 * CFG.n_protons < ref["mlp"].meta["protons_kept"] <= ref["mlp"].meta["protons_exited"]
    assert not np.array_equal(ref["slp"].rsp, ref["mlp"].rsp) and ref["mlp"].dose_mGy.max() > 0
    c = CFG.n_u // 2
    assert abs(float(np.median(ref["mlp"].rsp[c - 5:c + 5, c + 12:c + 16])) - 1.0) < 0.15

    # resume: one task file lost -> only it runs again; the others are read back and wait for it
    (tmp_path / "a" / "partials" / "chunk-000001.safetensors").unlink()
    with connect(ClusterConfig(workers=2, processes=False)) as (client, _info):
        again, st = run_ct(client, CFG, METHODS, tmp_path / "a", angles_per_task=3)
    assert (st[0].computed, st[0].reused) == (1, 2) and again["mlp"].meta["dask"]["reused_tasks"] == 2
    assert all(_arrays(again[m]) == _arrays(ref[m]) for m in METHODS)

    # any arrival order: the task files' angles fed last task first give the same bytes
    job = CTJob.make(CFG, METHODS, 3)
    red = CTReduction(job.setup())
    dose = DoseTally(job.tables(red.setup).grid)
    for i in (2, 1, 0):
        part, meta = load_partial(tmp_path / "a" / "partials" / f"chunk-{i:06d}.safetensors")
        assert meta["angles"] == [3 * i, min(3 * i + 3, 8)] and meta["job"] == job.fingerprint
        dose.energy_q += part["dose_q"]
        for a in reversed(angles_of_partial(job, part)):
            red.add(a)
        if i:
            assert red.next == 0 and len(red.waiting) == 8 - 3 * i  # nothing summed before angle 0 is in
    assert all(_arrays(s) == _arrays(ref[m]) for m, s in red.finish(dose, 0.0).items())
    with pytest.raises(PPNNError, match="projection 0 given twice"):
        red.add(angles_of_partial(job, part)[0])


def test_ct_job_refuses_bad_plans() -> None:
    with pytest.raises(PPNNError, match="angles per task"):
        CTJob.make(CFG, METHODS, 0)
    with pytest.raises(PPNNError, match="method names"):
        CTJob.make(CFG, [], 1)
    red = CTReduction(CTJob.make(CFG, ["slp"], 1).setup())
    with pytest.raises(PPNNError, match="8 of 8 projections missing"):
        red.finish(DoseTally(CTJob.make(CFG, ["slp"], 1).tables(red.setup).grid), 0.0)


COMMON = ["ct", "--phantom", "ctp404", "--method", "mlp", "--protons", "20000", "--angles", "8", "--pixel-mm", "2",
          "--field-half-mm", "60", "--seed", "5", "--no-progress"]


def test_cli_ct_on_dask_writes_the_file_of_the_one_process_command(tmp_path) -> None:
    """``ppnn ct --dask-dir --workers 2`` (a LocalCluster of 2 worker processes) writes the data sets and the
    metadata (but the times and the cluster) of the plain command."""
    py = [sys.executable, "-m", "ppnn", *COMMON]
    subprocess.run([*py, "--dask-dir", str(tmp_path / "parts"), "--workers", "2", "--angles-per-task", "3",
                    "--out", str(tmp_path / "d.h5")], check=True, capture_output=True)
    assert main([*COMMON, "--out", str(tmp_path / "s.h5")]) == 0
    with h5py.File(tmp_path / "d.h5") as d, h5py.File(tmp_path / "s.h5") as s:
        assert sorted(d) == sorted(s) and {"rsp", "sinogram_central_mm", "dose_mGy"} <= set(s)
        assert all(d[k][()].tobytes() == s[k][()].tobytes() for k in s)
        md, ms = json.loads(d.attrs["meta"]), json.loads(s.attrs["meta"])
        assert {k: str(v) for k, v in d.attrs.items() if k != "meta"} == {k: str(v) for k, v in s.attrs.items()
                                                                          if k != "meta"}
    assert _untimed(md) == _untimed(ms) and "dask" not in ms
    rss = md["dask"].pop("peak_rss")  # this process, 2 worker processes (the scheduler runs in this one)
    assert rss["processes"] == 3 and len(rss["workers_MB"]) == 2
    assert rss["sum_of_peaks_MB"] == pytest.approx(rss["client_MB"] + sum(rss["workers_MB"].values()))
    assert md["dask"] == {"tasks": 3, "angles_per_task": 3, "reused_tasks": 0, "workers": 2,
                          "scheduler": "LocalCluster"}
    assert len(list((tmp_path / "parts" / "partials").iterdir())) == 3


@pytest.mark.parametrize("extra, words", [
    (["--dask-dir", "{tmp}/x", "--workers", "0"], "workers: expected an int in [1, 4096], got 0"),
    (["--workers", "2"], "only with --dask-dir"),
    (["--dask-dir", "{tmp}/x", "--angles-per-task", "0"], "angles per task"),
    (["--dask-dir", "{tmp}/x", "--scheduler", "tcp://127.0.0.1:9"], "scheduler tcp://127.0.0.1:9: cannot connect"),
    (["--dask-dir", "{tmp}/x", "--tracks", "{tmp}/t.h5"], "only with --phantom"),
])
def test_cli_ct_bad_dask_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, monkeypatch, extra, words) -> None:
    real = cluster_module.Client
    # nothing listens on port 9: Dask retries until the connect timeout (20 s in the command; 1 s here)
    monkeypatch.setattr(cluster_module, "Client", lambda address, timeout=None, **kw: real(address, timeout="1s", **kw))
    capsys.readouterr()
    rc = main([*COMMON, *(a.format(tmp=tmp_path) for a in extra), "--out", str(tmp_path / "c.h5")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and words in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow  # RTK's import and two reconstructions, one worker process: about 25 s on 2 shared cores
def test_volume_on_dask_is_the_bytes_of_the_one_process_volume(tmp_path) -> None:
    """``run_volume`` (2 in-process workers, 3 tasks) and ``ppnn ct --volume --dask-dir`` (1 worker process)
    give the projections of ``make_volume`` byte for byte, and its RTK volumes (FDK to RTK's own
    reproducibility: under load two FDK runs of the same stack were seen to differ by 7.5e-9)."""
    from ppnn.imaging.volume import VolumeConfig, make_volume, read_volume, volume_projection, volume_setup
    from ppnn.sim.voxel_transport import voxel_tables

    vc = VolumeConfig(CTConfig("ctp404", method="mlp", n_protons=12_000, n_angles=6, seed=4, pixel_mm=4.0,
                               field_half_mm=60.0, sart_iterations=2))
    ref = make_volume(vc)
    with connect(ClusterConfig(workers=2, processes=False)) as (client, _info):
        vol, st = run_volume(client, vc, tmp_path / "v", angles_per_task=2)
    assert (st[0].stage, st[0].n_chunks) == ("volume", 3) and vol.meta["dask"]["tasks"] == 3
    stack = {}  # the projections RTK gets, from the task files: exactly the one-process ones
    assert len(list((tmp_path / "v" / "partials").iterdir())) == 3
    for i in range(3):
        part, _meta = load_partial(tmp_path / "v" / "partials" / f"chunk-{i:06d}.safetensors")
        for j, k in enumerate(part["angle"]):
            stack[int(k)] = part["projection_bits"][j].view(np.float64)
    setup = volume_setup(vc)
    tables = voxel_tables(setup.simulation(0))
    ref_stack = np.stack([volume_projection(setup, k, tables)[0]["mlp"] for k in range(6)])
    assert np.stack([stack[k] for k in range(6)]).tobytes() == ref_stack.tobytes()
    assert ref.projections_mm.shape == (6, 8, 31) and np.count_nonzero(ref.projections_mm) > 6 * 8 * 10
    for got in (vol, None):
        if got is None:  # the command, on a LocalCluster of one worker process
            assert main(["ct", "--phantom", "ctp404", "--method", "mlp", "--protons", "12000", "--angles", "6",
                         "--seed", "4", "--pixel-mm", "4", "--field-half-mm", "60", "--sart-iterations", "2",
                         "--volume", "--dask-dir", str(tmp_path / "c"), "--workers", "1", "--no-progress",
                         "--out", str(tmp_path / "v.h5")]) == 0
            got = read_volume(tmp_path / "v.h5")
            assert got.meta["dask"]["workers"] == 1
        assert got.rsp_true.tobytes() == ref.rsp_true.tobytes()
        assert np.allclose(got.rsp, ref.rsp, rtol=0, atol=1e-6) and np.allclose(got.extra["rsp_sart"],
                                                                                ref.extra["rsp_sart"], rtol=0, atol=1e-6)
        assert np.array_equal(got.projections_mm, ref.projections_mm.astype(got.projections_mm.dtype))
        assert _untimed(got.meta) == _untimed(ref.meta)


def test_volume_with_the_hull_on_dask_is_the_bytes_of_the_one_process_volume(tmp_path) -> None:
    """A cone volume of the 3-D module in air with the known hull on 2 in-process workers (one angle per task, both
    workers' tasks sharing one cached set-up): the projections of ``make_volume`` byte for byte, its hull and its
    protons missing it (each projection counts on its own copy of the hull paths)."""
    from ppnn.imaging.volume import VolumeConfig, centred_rows_mm, make_volume

    cfg = CTConfig("ctp404-3d", method="mlp", n_protons=6000, n_angles=4, seed=2, pixel_mm=5.0, physics="em",
                   sart_iterations=1, hull="known")
    vc = VolumeConfig(cfg, centred_rows_mm(cfg.phantom, 5.0, 2), source_distance_mm=1000.0)
    ref = make_volume(vc)
    with connect(ClusterConfig(workers=2, processes=False)) as (client, _info):
        vol, st = run_volume(client, vc, tmp_path / "v", angles_per_task=1)
    assert st[0].n_chunks == 4 and vol.meta["dask"]["tasks"] == 4
    assert vol.projections_mm.tobytes() == ref.projections_mm.tobytes() and vol.rsp_true.tobytes() == ref.rsp_true.tobytes()
    assert np.allclose(vol.rsp, ref.rsp, rtol=0, atol=1e-6)
    assert _untimed(vol.meta) == _untimed(ref.meta) and vol.meta["hull"]["mode"] == "known"
    # the 75 mm body in a field of +-82.5 mm: some protons miss it, a few per cent
    assert 0.03 < ref.meta["protons_missing_hull"] / ref.meta["protons_exited"] < 0.15
