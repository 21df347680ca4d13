"""The app's Scan job (ppnn.app.cluster_view): the same bytes as ``ppnn scan``, progress per stage,
one-line failures with the cluster closed; the torch code path of the estimator step on the CPU."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from distributed import KilledWorker, LocalCluster

import ppnn.distributed.cluster as dist_cluster
import ppnn.distributed.scan_job as dist_scan
from ppnn.app import cluster_view
from ppnn.cli.main import main
from ppnn.core.errors import PPNNError
from ppnn.distributed.backend import CPUStep, make_step
from ppnn.distributed.cluster import ClusterConfig
from ppnn.distributed.partials import empty_bin_partial
from ppnn.reco.registry import estimator_for_tracks
from ppnn.sim.phantom import get_phantom
from ppnn.sim.transport import SimulationConfig, simulate

ROOT = Path(__file__).resolve().parents[1]


class FakeBar:
    def __init__(self, text: str) -> None:
        self.calls = [(0.0, text)]

    def progress(self, frac: float, text: str) -> None:
        self.calls.append((frac, text))


def test_app_job_gives_the_bytes_of_ppnn_scan(tmp_path, capsys) -> None:
    """The page's job (an embedded LocalCluster of one worker process, fused) and ``ppnn scan`` with its
    command line on another cluster (two in-process workers, stored tracks) write the same result files."""
    req = cluster_view.ScanRequest(protons=6000, physics="em", seed=7, protons_per_task=2000, workers=1)
    bars = cluster_view.StageBars(FakeBar)
    seen = []
    out = cluster_view.run_job(req, progress=bars, on_connect=lambda _c, info: seen.append(info))
    assert out.out is None and seen and seen[0].embedded and seen[0].workers == 1
    assert bars.state == {"simulate+reconstruct+bin": (3, 3), "reduce": (2, 2)}  # 3 chunks, 2 tree additions
    assert bars.bars["reduce"].calls[-1] == (1.0, "Reduce (tree sum): 2 / 2 additions")
    run = json.loads(out.files["run.json"])
    assert run["protons_per_task"] == 2000 and run["cluster"]["workers"] == 1
    summary = cluster_view.run_summary(out)
    assert (summary["seed"], summary["chunks"], summary["workers"], summary["bootstrap seed"]) == (7, 3, 1, 1)
    assert json.loads(out.files["result.json"])["meta"]["source"]["seed"] == 7
    view = cluster_view.result_view(out.result, req.method)
    table = view.table
    assert np.array_equal(table["rmse_mm"], out.result.rmse_mm) and 0 < table["fraction_kept"][0] <= 1
    assert len(view.figure.data) == 2  # the band and the curve

    cli = tmp_path / "cli"
    args = cluster_view.ScanRequest(**{**req.__dict__, "fused": False, "protons_per_task": 4000}).cli_args(cli)
    with LocalCluster(n_workers=2, processes=False, dashboard_address="127.0.0.1:0") as cluster:
        args[args.index("--workers"):args.index("--workers") + 2] = ["--scheduler", cluster.scheduler_address]
        assert main(args + ["--no-progress"]) == 0
    capsys.readouterr()
    for name in ("result.safetensors", "result.json"):
        assert (cli / name).read_bytes() == out.files[name], name
    # the same job with another seed is another result
    other = cluster_view.run_job(cluster_view.ScanRequest(**{**req.__dict__, "seed": 8, "out": str(tmp_path / "kept")}))
    assert other.out == str((tmp_path / "kept").resolve()) and (tmp_path / "kept" / "result.json").is_file()
    assert other.files["result.safetensors"] != out.files["result.safetensors"]


def test_a_failed_job_is_one_line_and_its_cluster_is_closed(monkeypatch) -> None:
    clusters = []

    class Recorded(LocalCluster):
        def __init__(self, *a, **kw) -> None:
            super().__init__(*a, **kw)
            clusters.append(self)

    def lost(*_args, **_kw):
        raise KilledWorker("scan-000000", SimpleNamespace(address="tcp://127.0.0.1:1"), 3)

    monkeypatch.setattr(dist_cluster, "LocalCluster", Recorded)
    monkeypatch.setattr(dist_scan, "scan_task", lost)  # runs in this process: in-process workers
    monkeypatch.setattr(cluster_view.ScanRequest, "cluster_config", lambda self: ClusterConfig(workers=1, processes=False))
    req = cluster_view.ScanRequest(protons=1000, physics="em", protons_per_task=500)
    with pytest.raises(PPNNError, match=r"^the Dask job failed: KilledWorker") as exc:
        cluster_view.run_job(req)
    assert "\n" not in str(exc.value)
    assert len(clusters) == 1 and clusters[0].status.name == "closed"


def test_bad_requests_are_one_line() -> None:
    for kw, match in (({"protons": 10}, "protons"), ({"method": "ppnn"}, "method"), ({"physics": "x"}, "physics"),
                      ({"cluster": "scheduler", "scheduler": "localhost"}, "scheduler"), ({"workers": 0}, "workers"),
                      ({"protons_per_task": True}, "protons per task")):
        with pytest.raises(PPNNError, match=match):
            cluster_view.ScanRequest(**kw)
    assert cluster_view.ScanRequest(cluster="scheduler", scheduler=" tcp://h:1 ").cluster_config().scheduler == "tcp://h:1"
    assert cluster_view.ScanRequest(workers=3).cluster_config().local_shape() == (3, 1)


def test_device_cuda_without_cuda_is_one_line_before_any_cluster(tmp_path, capsys, monkeypatch) -> None:
    """``--device cuda`` on a machine whose torch sees no device: exit 2, one line, nothing written."""
    monkeypatch.setattr(dist_scan, "device_available", lambda: False)
    out = tmp_path / "o"
    assert main(["scan", "--protons", "1000", "--device", "cuda", "--out", str(out), "--no-progress"]) == 2
    assert main(["scan", "--protons", "1000", "--device", "cuda", "--method", "csp", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["ppnn scan: error: device cuda: torch sees no CUDA device on this machine (use --device auto or cpu)",
                   "ppnn scan: error: device cuda: method csp has no torch form (slp, mlp, mlp-numba and ppnn have)"]
    assert not out.exists()


def test_torch_code_path_on_the_cpu_gives_the_bytes_of_the_cpu_step() -> None:
    """The CUDA step's code (TorchStep) run by torch on the CPU bins simulated tracks with mlp-numba into
    the same integers as the CPU step (float64 operator products on both sides, stored as float32)."""
    ts = simulate(SimulationConfig(phantom=get_phantom("water"), energy_MeV=200.0, physics="em", n_protons=3000,
                                   seed=5, plane_spacing_mm=5.0))
    est, _ = estimator_for_tracks("mlp-numba", ts, dtype=np.float32)
    keys = np.arange(ts.n_tracks, dtype=np.int64)
    fields = {k: np.asarray(getattr(ts, k)) for k in ("x_mm", "y_mm", "theta_in_rad", "theta_out_rad",
                                                       "phi_in_rad", "phi_out_rad")}
    sums = []
    for step in (CPUStep(est, 1024), make_step(est, 1024, "torch-cpu", 16)):
        part = empty_bin_partial(16, ts.z_mm.size)
        for a in range(0, ts.n_tracks, 1024):
            step.bin_block({k: v[a:a + 1024] for k, v in fields.items()}, keys[a:a + 1024], part)
        sums.append(step.finish(part))
    assert sums[0]["sq_fixed"][:, 1:-1].min() > 0
    assert sums[0]["sq_fixed"].tobytes() == sums[1]["sq_fixed"].tobytes()
    assert sums[0]["count"].tobytes() == sums[1]["count"].tobytes()


def _page(tmp_path, monkeypatch, **state_):
    from streamlit.testing.v1 import AppTest

    for k, v in {"PPNN_APP_DATA_DIR": str(tmp_path / "tracks"), "PPNN_APP_MODEL_DIR": str(tmp_path / "models"),
                 "PPNN_APP_BENCH_DIR": str(tmp_path / "bench"), "PPNN_APP_DATASETS": "water200_full"}.items():
        monkeypatch.setenv(k, v)
    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=240)
    for k, v in state_.items():
        at.session_state[k] = v
    return at.switch_page("pages/14_Cluster_run.py").run()


def test_scan_page_runs_a_small_job_and_shows_a_failure_as_one_message(tmp_path, monkeypatch) -> None:
    at = _page(tmp_path, monkeypatch, scan_protons=2000, scan_physics="em", scan_protons_per_task=1000,
               scan_workers=1)
    assert not at.exception and not at.error and not at.success  # nothing runs before the button
    at.button[0].click().run()
    assert not at.exception and not at.error, [e.value for e in at.exception] + [e.value for e in at.error]
    assert "tracks binned" in at.success[0].value and "1 workers" in at.success[0].value
    assert any("cluster was closed" in c.value for c in at.caption)
    assert any(c.value.startswith("ppnn scan --protons 2000 --physics em") for c in at.code)
    at.session_state["scan_cluster"] = "scheduler"
    at.session_state["scan_scheduler"] = "localhost:1"
    at.button[0].click().run()
    assert not at.exception and [e.value for e in at.error] == [
        "scan: scheduler: expected an address like tcp://HOST:PORT, got 'localhost:1'"]
