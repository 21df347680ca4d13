"""The Scan page's job (no Streamlit): a ``ppnn scan``-style Dask job from the app, its progress and result.

Thin layer over :func:`ppnn.distributed.scan_job.run_scan` (the function behind ``ppnn scan``):

* :class:`ScanRequest` - the page's choices (protons, physics, method, seed, chunking,
  a LocalCluster of ``workers`` or a scheduler address), validated on construction, with
  the equivalent command line (:meth:`ScanRequest.cli_args`);
* :func:`run_job` - the scan into a temporary folder (or a given one), its files read
  back as bytes; the cluster is closed afterwards, also when the job fails, and a
  failure of the cluster is one :class:`~ppnn.core.errors.PPNNError` line;
* :class:`StageBars` - the job's ``progress(stage, done, total)`` events (the same
  callback the CLI's bars draw from) as one bar per stage;
* :func:`result_table`, :func:`result_view`, :func:`run_summary` - what the page shows.

The simulated scan is the CLI's default phantom and beam: 200 mm of water, 200 MeV.
"""

from __future__ import annotations

import asyncio
import importlib.util
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from distributed import KilledWorker
from distributed.comm.core import CommClosedError

from ppnn.analysis.figure_views import FigureView
from ppnn.analysis.rmse import rmse_vs_depth_figure
from ppnn.cli import pathcheck
from ppnn.core.errors import PPNNError
from ppnn.distributed.cluster import ClusterConfig, ClusterInfo, machine_cores
from ppnn.distributed.jobs import BinSpec, RecoSpec
from ppnn.distributed.result import ScanResult
from ppnn.distributed.scan_job import Progress, run_scan
from ppnn.sim.phantom import get_phantom
from ppnn.sim.transport import SimulationConfig

__all__ = [
    "SCAN_METHODS",
    "SCAN_PHYSICS",
    "CLUSTER_MODES",
    "RESULT_FILES",
    "STAGE_LABELS",
    "ScanRequest",
    "ScanOutcome",
    "StageBars",
    "default_workers",
    "dashboard_available",
    "run_job",
    "result_table",
    "result_view",
    "run_summary",
]

#: methods offered: those that need no model (PPNN: ``ppnn scan --method ppnn --model DIR``)
SCAN_METHODS: tuple[str, ...] = ("mlp-numba", "mlp", "slp", "csp")
SCAN_PHYSICS: tuple[str, ...] = ("full", "em")
#: ``local``: an embedded LocalCluster of ``workers``; ``scheduler``: a running Dask scheduler
CLUSTER_MODES: tuple[str, ...] = ("local", "scheduler")
#: the files of a finished scan that the page offers (result and provenance; no tracks, no partials)
RESULT_FILES: tuple[str, ...] = ("result.safetensors", "result.json", "run.json")
#: progress stages of :func:`ppnn.distributed.scan_job.run_scan`, as the page names them
STAGE_LABELS: dict[str, str] = {"simulate": "Simulate", "reconstruct+bin": "Reconstruct and bin",
                                "simulate+reconstruct+bin": "Simulate, reconstruct and bin (fused)",
                                "reduce": "Reduce (tree sum)"}
#: most primaries the page accepts (a larger job belongs to the CLI)
MAX_PROTONS = 100_000_000


def default_workers() -> int:
    """Workers of the default LocalCluster: one single-threaded worker per core of this machine."""
    return ClusterConfig().local_shape()[0]


def dashboard_available() -> bool:
    """Whether the Dask dashboard can be served (it needs bokeh)."""
    return importlib.util.find_spec("bokeh") is not None


def _int(name: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise PPNNError(f"{name}: expected an int in [{lo:,}, {hi:,}], got {v!r}")
    return int(v)


@dataclass(frozen=True)
class ScanRequest:
    """One scan job of the page (a simulated water scan; units in the names).

    Parameters
    ----------
    protons : int
        Primaries simulated (100 to :data:`MAX_PROTONS`).
    physics : {"full", "em"}
    method : str
        One of :data:`SCAN_METHODS`.
    seed : int >= 0
        Simulation seed (recorded in ``result.json``).
    protons_per_task : int
        Primaries per task (the chunking; also the tracks per reconstruct task).
    fused : bool
        Simulate, reconstruct and bin in one task per chunk (no tracks written) instead
        of a track store and a separate reconstruct+bin stage.
    cluster : {"local", "scheduler"}
    workers : int
        Workers of the LocalCluster (``cluster="local"``).
    scheduler : str
        Scheduler address ``tcp://HOST:PORT`` (``cluster="scheduler"``).
    out : str
        Output folder (seen by every worker); empty: a temporary folder, removed after the run.
    """

    protons: int = 100_000
    physics: str = "full"
    method: str = "mlp-numba"
    seed: int = 1
    protons_per_task: int = 25_000
    fused: bool = True
    cluster: str = "local"
    workers: int = 1
    scheduler: str = ""
    out: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "protons", _int("protons", self.protons, 100, MAX_PROTONS))
        object.__setattr__(self, "seed", _int("seed", self.seed, 0, 2**31 - 1))
        object.__setattr__(self, "protons_per_task", _int("protons per task", self.protons_per_task, 100, 1_000_000))
        object.__setattr__(self, "workers", _int("workers", self.workers, 1, 4096))
        for name, options in (("physics", SCAN_PHYSICS), ("method", SCAN_METHODS), ("cluster", CLUSTER_MODES)):
            if getattr(self, name) not in options:
                raise PPNNError(f"{name}: expected one of {', '.join(options)}, got {getattr(self, name)!r}")
        object.__setattr__(self, "scheduler", str(self.scheduler).strip())
        object.__setattr__(self, "out", str(self.out).strip())
        object.__setattr__(self, "fused", bool(self.fused))
        if self.cluster == "scheduler":
            ClusterConfig(scheduler=self.scheduler or "(empty)")  # the address check of the library

    def cluster_config(self) -> ClusterConfig:
        """The LocalCluster of ``workers`` or the scheduler."""
        if self.cluster == "scheduler":
            return ClusterConfig(scheduler=self.scheduler)
        return ClusterConfig(workers=self.workers)

    def simulation_config(self) -> SimulationConfig:
        """The simulated scan: ``ppnn scan``'s default phantom (200 mm water) and beam (200 MeV)."""
        return SimulationConfig(phantom=get_phantom("water"), energy_MeV=200.0, physics=self.physics,
                                n_protons=self.protons, seed=self.seed)

    def reco_spec(self) -> RecoSpec:
        """The estimator step (``device`` auto: CUDA when every worker sees one)."""
        return RecoSpec(method=self.method)

    def cli_args(self, out: str | Path) -> list[str]:
        """The ``ppnn scan`` arguments of the same job into ``out`` (same bytes of ``result.*``)."""
        args = ["scan", "--protons", str(self.protons), "--physics", self.physics, "--seed", str(self.seed),
                "--method", self.method, "--protons-per-task", str(self.protons_per_task),
                "--rows-per-task", str(self.protons_per_task)]
        args += ["--no-keep-tracks"] if self.fused else []
        args += ["--scheduler", self.scheduler] if self.cluster == "scheduler" else ["--workers", str(self.workers)]
        return args + ["--out", str(out)]


@dataclass(frozen=True, eq=False)
class ScanOutcome:
    """A finished job: the result, ``run.json``, the cluster, and the files as bytes."""

    request: ScanRequest
    result: ScanResult
    run: dict[str, Any]
    cluster: ClusterInfo
    files: dict[str, bytes]
    out: str | None  # the kept output folder (None: it was temporary)


class StageBars:
    """One progress bar per stage, drawn from ``progress(stage, done, total)`` events.

    Parameters
    ----------
    new_bar : callable(label) -> bar
        Makes a bar (e.g. ``st.progress``) the first time a stage reports; a bar has
        ``progress(fraction, text=...)``.
    """

    def __init__(self, new_bar: Callable[[str], Any]) -> None:
        self._new_bar = new_bar
        self.bars: dict[str, Any] = {}
        #: the last ``(done, total)`` of each stage, in the order the stages began
        self.state: dict[str, tuple[int, int]] = {}

    @staticmethod
    def text(stage: str, done: int, total: int) -> str:
        """``"Reduce (tree sum): 3 / 7 chunks"``."""
        unit = "additions" if stage == "reduce" else "chunks"
        return f"{STAGE_LABELS.get(stage, stage)}: {done:,} / {total:,} {unit}"

    def __call__(self, stage: str, done: int, total: int) -> None:
        """The :data:`ppnn.distributed.scan_job.Progress` callback."""
        bar = self.bars.get(stage)
        if bar is None:
            bar = self.bars[stage] = self._new_bar(self.text(stage, 0, total))
        self.state[stage] = (int(done), int(total))
        frac = min(max(done / total, 0.0), 1.0) if total else 1.0
        bar.progress(frac, text=self.text(stage, done, total))


#: a lost worker, a closed connection, a timeout or a cancelled future: the job's failure, not the app's
_CLUSTER_ERRORS = (KilledWorker, CommClosedError, TimeoutError, asyncio.CancelledError)


def run_job(request: ScanRequest, *, progress: Progress | None = None,
            on_connect: Callable[[Any, ClusterInfo], None] | None = None) -> ScanOutcome:
    """Run ``request`` with :func:`ppnn.distributed.scan_job.run_scan` and read its files back.

    The output folder is ``request.out`` (checked like ``ppnn scan --out``; an interrupted
    job there resumes from its chunk files), or a temporary folder removed afterwards.
    The cluster is closed when the call returns, whatever happened.

    Raises
    ------
    PPNNError
        Bad input, or the job failed on the cluster (one line).
    """
    if request.out:
        out = pathcheck.output_dir(request.out, option="output folder")
        return _run(request, out, progress, on_connect, str(out.resolve()))
    with tempfile.TemporaryDirectory(prefix="ppnn-scan-") as tmp:
        return _run(request, Path(tmp) / "scan", progress, on_connect, None)


def _message(exc: BaseException) -> str:
    """One line of ``exc`` (some Dask errors cannot be printed outside the scheduler)."""
    try:
        return pathcheck.one_line(exc) or "no message"
    except Exception:  # noqa: BLE001 - str() of a foreign exception
        return "no message"


def _run(request: ScanRequest, out: Path, progress: Progress | None,
         on_connect: Callable[[Any, ClusterInfo], None] | None, kept: str | None) -> ScanOutcome:
    try:
        rep = run_scan(out, cluster=request.cluster_config(), simulation=request.simulation_config(),
                       keep_tracks=not request.fused, reco=request.reco_spec(), bins=BinSpec(),
                       rows_per_task=request.protons_per_task, protons_per_task=request.protons_per_task,
                       progress=progress, on_connect=on_connect)
    except _CLUSTER_ERRORS as exc:
        raise PPNNError(f"the Dask job failed: {type(exc).__name__}: {_message(exc)}") from None
    files = {name: (rep.out / name).read_bytes() for name in RESULT_FILES}
    return ScanOutcome(request, rep.result, rep.run, rep.cluster, files, kept)


def result_table(result: ScanResult, method: str) -> pd.DataFrame:
    """RMSE per depth with its bootstrap interval, in the columns of the RMSE-vs-depth figure."""
    n = result.z_mm.size
    kept = result.sim.get("n_kept")
    frac = float(kept[0]) / float(result.sim["n_started"][0]) if kept is not None and "n_started" in result.sim else 1.0
    physics = result.meta.get("source", {}).get("physics", "")
    return pd.DataFrame({"dataset": [f"scan ({physics})" if physics else "scan"] * n, "method": [method] * n,
                         "cut": ["no cut"] * n, "k": [np.nan] * n, "fraction_kept": [frac] * n,
                         "z_mm": result.z_mm, "rmse_mm": result.rmse_mm, "ci_lo_mm": result.ci_lo_mm,
                         "ci_hi_mm": result.ci_hi_mm})


def result_view(result: ScanResult, method: str) -> FigureView:
    """:func:`ppnn.analysis.rmse.rmse_vs_depth_figure` of :func:`result_table`, with the table."""
    table = result_table(result, method)
    return FigureView(rmse_vs_depth_figure(table, title="RMSE vs depth of the scan (exact sums, bootstrap 95% CI)"),
                      table)


def run_summary(outcome: ScanOutcome) -> dict[str, Any]:
    """Seed, chunking, cluster and timings of a finished job (from ``result.json`` and ``run.json``)."""
    r, run, req = outcome.result, outcome.run, outcome.request
    boot = r.meta.get("bootstrap", {})
    stages = {s["stage"]: s for s in run.get("stages", [])}
    first = stages.get("simulate+reconstruct+bin") or stages.get("simulate") or {}
    return {"protons": req.protons, "tracks binned": r.n_tracks, "physics": req.physics, "seed": req.seed,
            "method": req.method, "backend": r.meta.get("backend"), "protons per task": run.get("protons_per_task"),
            "chunks": first.get("n_chunks"), "workers": outcome.cluster.workers, "threads": outcome.cluster.threads,
            "scheduler": outcome.cluster.scheduler, "embedded cluster": outcome.cluster.embedded,
            "bootstrap seed": boot.get("seed"), "bootstrap replicates": boot.get("n_boot"),
            "bootstrap groups": boot.get("n_groups"), "seconds": round(float(run.get("seconds", 0.0)), 2),
            "mean interior RMSE (mm)": r.mean_interior_rmse_mm}
