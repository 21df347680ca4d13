"""ppnn.distributed on a real LocalCluster: the same bytes on 1 and 2 workers and any chunking, resuming,
simulate stage vs ppnn.sim.transport.simulate, fused vs stored scans, the ``ppnn scan`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from distributed import LocalCluster

from ppnn import __version__
from ppnn.cli.main import main
from ppnn.core.errors import PPNNError
from ppnn.distributed.cluster import ClusterConfig
from ppnn.distributed.jobs import BinSpec, RecoSpec
from ppnn.distributed.scan_job import run_scan
from ppnn.distributed.sources import ChunkedTrackStore
from ppnn.eval.metrics import rmse_per_depth
from ppnn.io.trackset import TrackSetMeta, TrackSetWriter, read_trackset
from ppnn.reco.pipeline import reconstruct
from ppnn.reco.registry import estimator_for_tracks
from ppnn.sim.phantom import get_phantom
from ppnn.sim.transport import SimulationConfig, simulate

THREADS1 = ClusterConfig(workers=1, processes=False)
THREADS2 = ClusterConfig(workers=2, processes=False)


def write_tracks(path, n: int, *, n_planes: int = 21, seed: int = 0, chunk: int = 250_000):
    """A track-set file of ``n`` random tracks through 200 mm of water (fast; not physics).

    Entry/exit positions and angles with MCS-like spreads; the interior "truth" is the chord
    plus a sine bridge of random amplitude, so every estimator has a non-zero error.
    """
    z = np.linspace(0.0, 200.0, n_planes)
    meta = TrackSetMeta(phantom={"name": "water", "slabs": [{"material": "G4_WATER", "thickness_mm": 200.0}]},
                        energy_MeV=200.0, physics="synthetic", seed=seed, protons_simulated=n,
                        software_version=__version__, source="synthetic")
    rng = np.random.default_rng(seed)
    bridge = np.sin(np.pi * z / 200.0)[None, :]
    with TrackSetWriter(path, z, meta) as w:
        for s in range(0, n, chunk):
            c = min(chunk, n - s)
            rows = {}
            for axis, ang in (("x", "theta"), ("y", "phi")):
                a_in, a_out = rng.normal(0, 2.0, c), rng.normal(0, 3.6, c)
                rows[f"{ang}_in_rad"] = rng.normal(0, 0.003, c)
                rows[f"{ang}_out_rad"] = rng.normal(0, 0.038, c)
                amp = rng.normal(0, 1.0, c)[:, None]
                rows[f"{axis}_mm"] = a_in[:, None] + (a_out - a_in)[:, None] * z / 200.0 + amp * bridge
            rows["energy_in_MeV"] = np.full(c, 200.0)
            rows["energy_out_MeV"] = 86.5 + 2.1 * rng.standard_normal(c)
            rows["nuclear"] = np.zeros(c, np.int8)
            w.append(rows)
    return path


@pytest.fixture(scope="module")
def million(tmp_path_factory):
    return write_tracks(tmp_path_factory.mktemp("dist") / "tracks1e6.h5", 1_000_000, seed=11)


def _bytes(folder) -> tuple[bytes, bytes]:
    return (folder / "result.safetensors").read_bytes(), (folder / "result.json").read_bytes()


def test_million_protons_same_bytes_on_1_and_2_workers_and_any_chunking(million, tmp_path) -> None:
    a = run_scan(tmp_path / "w1", cluster=THREADS1, tracks=million, rows_per_task=250_000)
    b = run_scan(tmp_path / "w2", cluster=THREADS2, tracks=million, rows_per_task=65_536,
                 reco=RecoSpec(block_rows=10_000))
    assert a.stages[0].n_chunks == 4 and b.stages[0].n_chunks == 16 and b.cluster.workers == 2
    assert _bytes(tmp_path / "w1") == _bytes(tmp_path / "w2")
    r = a.result
    assert r.n_tracks == 1_000_000 and r.meta["backend"] == "cpu" and r.meta["method"] == "mlp-numba"
    # independent computation: the in-memory pipeline and the evaluation's RMSE definition
    ts = read_trackset(million)
    est, _ = estimator_for_tracks("mlp-numba", ts, dtype=np.float32)
    px, py = reconstruct(ts, est)
    ref = rmse_per_depth(px, py, ts.x_mm, ts.y_mm)
    assert r.rmse_mm[0] == 0.0 and r.rmse_mm[-1] == 0.0  # the endpoints are the measurements
    assert np.allclose(r.rmse_mm, ref, rtol=1e-7, atol=1e-12)
    assert np.all(r.ci_lo_mm[1:-1] < ref[1:-1]) and np.all(ref[1:-1] < r.ci_hi_mm[1:-1])
    run = json.loads((tmp_path / "w2" / "run.json").read_text())
    assert run["cluster"]["workers"] == 2 and run["stages"][0]["computed"] == 16


def test_interrupted_scan_resumes_from_its_chunk_files(tmp_path) -> None:
    tracks = write_tracks(tmp_path / "t.h5", 60_000, seed=2)
    ref = run_scan(tmp_path / "ref", cluster=THREADS1, tracks=tracks, rows_per_task=5_000)

    class Stop(Exception):
        pass

    def interrupt(stage: str, done: int, total: int) -> None:
        if stage == "reconstruct+bin" and done >= 3:
            raise Stop

    out = tmp_path / "run"
    with pytest.raises(Stop):
        run_scan(out, cluster=THREADS2, tracks=tracks, rows_per_task=5_000, progress=interrupt)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["stages"]["reconstruct+bin"]["status"] == "running"
    assert not (out / "result.safetensors").exists()
    written = sorted(p.name for p in (out / "partials").glob("chunk-*.safetensors"))
    assert len(written) >= 3
    again = run_scan(out, cluster=THREADS2, tracks=tracks, rows_per_task=5_000)
    st = again.stages[0]
    assert st.reused >= 3 and st.reused + st.computed == 12
    assert _bytes(out) == _bytes(tmp_path / "ref")
    assert json.loads((out / "manifest.json").read_text())["stages"]["reconstruct+bin"]["status"] == "done"
    # another job (other bootstrap groups) never takes these chunk files
    other = run_scan(out, cluster=THREADS1, tracks=tracks, rows_per_task=5_000, bins=BinSpec(n_groups=64))
    assert other.stages[0].reused == 0 and other.stages[0].computed == 12
    assert ref.result.rmse_mm.tobytes() == other.result.rmse_mm.tobytes()  # RMSE: same; bands: other groups


def test_simulated_scan_matches_the_simulator_and_the_fused_scan(tmp_path) -> None:
    cfg = SimulationConfig(phantom=get_phantom("water"), energy_MeV=200.0, physics="full", n_protons=3000, seed=5,
                           plane_spacing_mm=10.0)
    stored = run_scan(tmp_path / "stored", cluster=THREADS2, simulation=cfg, protons_per_task=700,
                      rows_per_task=400)
    fused = run_scan(tmp_path / "fused", cluster=THREADS1, simulation=cfg, keep_tracks=False, protons_per_task=1100)
    assert _bytes(tmp_path / "stored") == _bytes(tmp_path / "fused")
    # the store holds exactly the tracks of the one-process simulator, in primary order
    ref = simulate(cfg)
    store = ChunkedTrackStore(tmp_path / "stored" / "tracks")
    assert store.n_tracks == ref.n_tracks == stored.result.n_tracks
    got = {k: np.concatenate([c[k] for c in store.iter_chunks(1000, ["x_mm", "theta_out_rad", "nuclear"])])
           for k in ("x_mm", "theta_out_rad", "nuclear")}
    for k, v in got.items():
        assert np.array_equal(v, getattr(ref, k)), k
    assert np.allclose(store.mean_inv_beta2p2_MeV2, ref.mean_inv_beta2p2_MeV2, rtol=1e-7)
    sim = stored.result.sim
    assert int(sim["n_started"][0]) == 3000 and int(sim["n_kept"][0]) == ref.n_tracks
    assert sim["nuclear"].tolist() == np.bincount(ref.nuclear, minlength=3).tolist()
    assert stored.stages[0].stage == "simulate" and stored.stages[0].n_chunks == 5


def test_bad_inputs_fail_before_anything_is_written(tmp_path, million) -> None:
    out = tmp_path / "never"
    with pytest.raises(PPNNError, match="either tracks"):
        run_scan(out, tracks=million, simulation=SimulationConfig(phantom=get_phantom("water"), energy_MeV=200.0))
    with pytest.raises(PPNNError, match="rows per task"):
        run_scan(out, cluster=THREADS1, tracks=million, rows_per_task=0)
    with pytest.raises(PPNNError, match="model"):
        run_scan(out, cluster=THREADS1, tracks=million, reco=RecoSpec(method="ppnn"))
    assert not out.exists()


def test_scan_command_on_a_running_scheduler(tmp_path, capsys) -> None:
    small = write_tracks(tmp_path / "s.h5", 20_000, seed=4)
    # --scheduler: the command joins a cluster it did not start (here an in-process one)
    with LocalCluster(n_workers=1, processes=False, dashboard_address="127.0.0.1:0") as cluster:
        assert main(["scan", "--tracks", str(small), "--out", str(tmp_path / "o"), "--scheduler",
                     cluster.scheduler_address, "--rows-per-task", "8000", "--no-progress"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith(str(tmp_path / "o")) and "20000 tracks" in line and "mean interior RMSE" in line
    assert (tmp_path / "o" / "result.json").is_file()
    bad = tmp_path / "bad"
    assert main(["scan", "--tracks", str(tmp_path / "missing.h5"), "--out", str(bad)]) == 2
    assert main(["scan", "--tracks", str(small), "--out", str(bad), "--method", "nope"]) == 2
    assert main(["scan", "--tracks", str(small), "--out", str(bad), "--device", "tpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("ppnn scan: error:") for e in err)
    assert not bad.exists()
