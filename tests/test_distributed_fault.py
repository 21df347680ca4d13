"""ppnn.distributed with worker processes: a worker killed mid-job is replaced and its chunks rerun, and the
result is the same bytes as an undisturbed run (nothing lost, nothing counted twice)."""

from __future__ import annotations

import os
import signal

import numpy as np

from ppnn.distributed.cluster import ClusterConfig, connect
from ppnn.distributed.scan_job import run_reco_bin, run_scan
from ppnn.distributed.sources import open_source
from test_distributed_scan_job import write_tracks


def test_worker_killed_mid_job_is_retried_without_double_counting(tmp_path) -> None:
    tracks = write_tracks(tmp_path / "t.h5", 300_000, seed=8)
    ref = run_scan(tmp_path / "ref", cluster=ClusterConfig(workers=1, processes=False), tracks=tracks,
                   rows_per_task=10_000)
    killed: dict[str, object] = {}
    with connect(ClusterConfig(workers=2, threads_per_worker=1, processes=True, dashboard=False)) as (client, info):
        assert info.workers == 2

        def kill_one(stage: str, done: int, total: int) -> None:
            if stage != "reconstruct+bin" or done < 1 or killed:
                return
            busy = {w: len(t) for w, t in client.processing().items() if t}
            if not busy:
                return
            victim = max(busy, key=busy.get)
            pid = client.run(os.getpid, workers=[victim])[victim]
            killed.update(worker=victim, pid=pid, tasks=busy[victim], done=done)
            os.kill(pid, signal.SIGKILL)

        result, stages = run_reco_bin(client, open_source(tracks), tmp_path / "run", rows_per_task=10_000,
                                      progress=kill_one)
        workers_after = set(client.scheduler_info()["workers"])
    assert killed and killed["tasks"] >= 1 and killed["done"] < 30  # killed while it was working, mid-job
    assert killed["worker"] not in workers_after  # the nanny started a new worker in its place
    assert stages[0].n_chunks == 30 and stages[0].computed == 30
    assert result.n_tracks == 300_000
    assert np.array_equal(result.count, ref.result.count)
    assert (tmp_path / "run" / "result.safetensors").read_bytes() == (tmp_path / "ref" / "result.safetensors").read_bytes()
