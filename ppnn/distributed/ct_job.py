"""CT slices on Dask: the scan of :func:`ppnn.imaging.ct.make_ct_multi`, a set of projection angles per task.

A projection's protons are one seeded simulation (``CTConfig.simulation(k)``) and its per-bin
cuts need all of them, so a task is a run of ``angles_per_task`` consecutive angles.  For
each of its angles a task runs :func:`ppnn.imaging.ct.ct_angle` - the very function the
one-process scan runs - and returns, per method, the angle's central-sinogram column, its
back-projected image, its kept and exited protons, and the task's integer dose tally.
Float64 arrays travel and are stored bit for bit (their bits as int64, so the chunk file is
a partial of :mod:`ppnn.distributed.partials`).

The driver feeds the angles to :class:`ppnn.imaging.ct.CTReduction` as tasks finish; it sums the
images in angle order (an early angle waits until the lower ones are in), so the slices are
the same bytes for any cluster, any ``angles_per_task`` and as :func:`make_ct_multi`; the
dose tallies are integers (exact in any order).  Finished tasks are chunk files in
``<out>/partials`` (atomic): an interrupted run resumes.

Volumes (:func:`run_volume`, :mod:`ppnn.imaging.volume`) the same way: a task runs
:func:`ppnn.imaging.volume.volume_projection` for its angles and returns their (n_v, n_u)
projections; the driver puts each in its place (no sum across angles) and runs RTK on the
stack (:func:`ppnn.imaging.volume.volume_from_projections`): the bytes of ``make_volume``.  A volume with a
hull (``hull`` known) runs so too: each projection counts the protons that miss it on its own copy of the hull
paths, and the counts travel with the projections (integers: any order gives the same sums).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from distributed import Client

from ppnn import __version__
from ppnn.core.errors import PPNNError
from ppnn.core.jsonable import to_jsonable
from ppnn.distributed.partials import Partial
from ppnn.distributed.sources import canonical_sha256
from ppnn.distributed.stages import (PARTIALS_DIR, Progress, StageStats, chunk_meta, partial_path, reusable_partials,
                                     run_chunks, update_manifest)
from ppnn.distributed.tasks import cached, saved
from ppnn.imaging.policies import policy_info
from ppnn.imaging.ct import CTAngle, CTConfig, CTReduction, CTSetup, CTSlice, ct_angle, ct_setup
from ppnn.imaging.volume import (CTVolume, VolumeConfig, add_projection_book, volume_from_projections,
                                 volume_projection, volume_setup, volume_tables)
from ppnn.sim.dose import DoseTally
from ppnn.sim.voxel_transport import voxel_tables

__all__ = ["CTJob", "ct_task", "angles_of_partial", "run_ct", "volume_task", "run_volume"]

#: largest angles per task (a task's images live in its memory together)
MAX_ANGLES_PER_TASK = 4096


@dataclass(frozen=True, eq=False)
class CTJob:
    """A CT scan of ``config`` along ``methods``, cut into tasks of ``angles_per_task`` angles (picklable);
    with ``volume`` the volume scan of that :class:`~ppnn.imaging.volume.VolumeConfig` (``config`` its ``ct``)."""

    config: CTConfig
    methods: tuple[str, ...]
    angles_per_task: int
    fingerprint: str
    volume: VolumeConfig | None = None

    @staticmethod
    def make(config: CTConfig | VolumeConfig, methods: list[str] | tuple[str, ...], angles_per_task: int = 1) -> CTJob:
        """Validate and fingerprint; a bad argument -> :class:`PPNNError` (one line).  A volume's ``methods``
        must be its ``ct.method``."""
        volume = config if isinstance(config, VolumeConfig) else None
        if volume is not None:
            config = volume.ct
            if tuple(methods) != (config.method,):
                raise PPNNError(f"volume: one method, its config's {config.method!r}; got {list(methods)!r}")
        if not isinstance(config, CTConfig):
            raise PPNNError(f"ct: expected a CTConfig, got {type(config).__name__}")
        if config.hull != "none" and volume is None:
            raise PPNNError("--hull with --dask-dir: not yet for a slice (a slice's hull runs in one process; "
                            "a --volume takes it)")
        if policy_info(config.policy).needs_prior:
            raise PPNNError(f"--policy {config.policy} with --dask-dir: not yet (its first pass runs in one process)")
        methods = tuple(dict.fromkeys(methods))
        if not methods or not all(isinstance(m, str) for m in methods):
            raise PPNNError(f"ct: expected one or more method names, got {methods!r}")
        if isinstance(angles_per_task, bool) or not isinstance(angles_per_task, int) \
                or not 1 <= angles_per_task <= MAX_ANGLES_PER_TASK:
            raise PPNNError(f"angles per task: expected an int in [1, {MAX_ANGLES_PER_TASK}], got {angles_per_task!r}")
        return CTJob(config, methods, angles_per_task, canonical_sha256(
            {"stage": "ct" if volume is None else "volume", "methods": list(methods), "angles_per_task": angles_per_task,
             "config": to_jsonable((config if volume is None else volume).to_json_dict()), "version": __version__}),
            volume)

    @property
    def n_tasks(self) -> int:
        """Tasks of the job."""
        return -(-self.config.n_angles // self.angles_per_task)

    def task_angles(self, index: int) -> range:
        """The angle indices of task ``index``."""
        lo = index * self.angles_per_task
        return range(lo, min(lo + self.angles_per_task, self.config.n_angles))

    def setup(self) -> CTSetup:
        """The scan's shared set-up (path models, image grid)."""
        return ct_setup(self.config, list(self.methods))

    def tables(self, setup: CTSetup) -> Any:
        """The voxel kernel tables every projection uses."""
        return voxel_tables(self.config.simulation(0, mc_planes=setup.mc_planes))


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, np.float64).view(np.int64)


def _floats(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, np.int64).view(np.float64)


def ct_task(job: CTJob, index: int) -> Partial:
    """Simulate, bin and back-project the angles of task ``index``; returns their shares as one partial:
    ``angle`` (a,), ``n_exited`` (a,), ``kept`` (M, a), ``sino_bits`` (M, a, n_u), ``image_bits``
    (M, a, n_u, n_u) and ``seconds_bits`` (a, 1 + 3 M) (float64 bits), ``dose_q`` (the grid's shape)."""
    setup = cached("ct-setup:" + job.fingerprint, job.setup)
    tables = cached("ct-tables:" + job.fingerprint, lambda: job.tables(setup))
    dose = DoseTally(tables.grid)
    shares = [ct_angle(setup, k, tables, dose) for k in job.task_angles(index)]
    ms = job.methods
    return {
        "angle": np.array([a.k for a in shares], np.int64),
        "n_exited": np.array([a.n_exited for a in shares], np.int64),
        "kept": np.array([[a.kept[m] for a in shares] for m in ms], np.int64),
        "sino_bits": _bits([[a.sino[m] for a in shares] for m in ms]),
        "image_bits": _bits([[a.image[m] for a in shares] for m in ms]),
        "seconds_bits": _bits([[*a.seconds["simulation"], *(t for m in ms for t in a.seconds[m])] for a in shares]),
        "dose_q": dose.energy_q,
    }


def angles_of_partial(job: CTJob, part: Partial) -> list[CTAngle]:
    """The :class:`~ppnn.imaging.ct.CTAngle` shares of a task's partial (the inverse of :func:`ct_task`)."""
    sino, image, sec = _floats(part["sino_bits"]), _floats(part["image_bits"]), _floats(part["seconds_bits"])
    ms = job.methods
    return [CTAngle(int(k), int(part["n_exited"][j]), {m: sino[i, j] for i, m in enumerate(ms)},
                    {m: image[i, j] for i, m in enumerate(ms)}, {m: int(part["kept"][i, j]) for i, m in enumerate(ms)},
                    {"simulation": (float(sec[j, 0]),),
                     **{m: tuple(float(t) for t in sec[j, 1 + 3 * i:4 + 3 * i]) for i, m in enumerate(ms)}})
            for j, k in enumerate(part["angle"])]


def volume_task(job: CTJob, index: int) -> Partial:
    """Simulate and bin the angles of a volume task ``index``: ``angle``, ``n_exited``, ``kept``, ``missing`` (the
    protons that missed the hull) (a,), ``projection_bits`` (a, n_v, n_u) and ``seconds_bits`` (a, 2)
    (simulation, binning; float64 bits)."""
    tables = cached("volume-tables:" + job.fingerprint, lambda: volume_tables(job.volume))
    setup = cached("volume-setup:" + job.fingerprint, lambda: volume_setup(job.volume, tables=tables))
    angles = job.task_angles(index)
    m = job.volume.ct.method
    out = [volume_projection(setup, k, tables) for k in angles]
    return {"angle": np.array(angles, np.int64), "n_exited": np.array([b["protons_exited"] for _p, b in out], np.int64),
            "kept": np.array([b["protons_kept"][m] for _p, b in out], np.int64),
            "missing": np.array([b["protons_missing_hull"][m] for _p, b in out], np.int64),
            "projection_bits": _bits([p[m] for p, _b in out]),
            "seconds_bits": _bits([[b["simulation_time_s"], b["binning_time_s"][m]] for _p, b in out])}


def _run_tasks(client: Client, job: CTJob, out: str | Path, task: Any, take: Any, resume: bool,
               progress: Progress | None) -> int:
    """The tasks of ``job`` (``task(job, i)``) on ``client``, partials in ``out/partials``; every task's partial -
    an interrupted run's read back first, then the others as they finish - goes to ``take(partial)`` and is
    dropped.  Returns the tasks read back."""
    stage = "ct" if job.volume is None else "volume"
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    folder = out / PARTIALS_DIR
    folder.mkdir(exist_ok=True)
    reused = reusable_partials(folder, job.fingerprint, job.n_tasks, resume)
    entry = {"fingerprint": job.fingerprint, "n_chunks": job.n_tasks, "angles_per_task": job.angles_per_task}
    update_manifest(out, stage, {"status": "running", **entry})
    done = sorted(reused)
    for i in done:
        take(reused.pop(i))

    def on_result(_i: int, f: Any) -> None:
        take(f.result())
        f.release()  # the driver keeps only what the reduction holds

    def submit(i: int) -> Any:
        angles = job.task_angles(i)
        return client.submit(saved, task, str(partial_path(folder, i)),
                             chunk_meta(job.fingerprint, i, {"angles": [angles.start, angles.stop]}), job, i,
                             key=f"{stage}-{job.fingerprint[:12]}-{i:06d}")

    # the tasks read back need no result: run_chunks only skips them
    run_chunks(client, stage, job.n_tasks, dict.fromkeys(done, {}), submit, progress, on_result)
    update_manifest(out, stage, {"status": "done", **entry})
    return len(done)


def run_ct(client: Client, config: CTConfig, methods: list[str], out: str | Path, *, angles_per_task: int = 1,
           resume: bool = True, progress: Progress | None = None) -> tuple[dict[str, CTSlice], list[StageStats]]:
    """The CT slices of ``config`` along ``methods`` on ``client`` (the bytes of :func:`make_ct_multi`), task
    partials in ``out/partials``; returns (slices by method, stage figures).  ``meta["dask"]`` of each slice
    records the tasks."""
    t0 = time.perf_counter()
    job = CTJob.make(config, methods, angles_per_task)
    setup = job.setup()
    dose = DoseTally(job.tables(setup).grid)
    red = CTReduction(setup)

    def take(part: Partial) -> None:
        dose.energy_q += part["dose_q"]
        for a in angles_of_partial(job, part):
            red.add(a)

    n_reused = _run_tasks(client, job, out, ct_task, take, resume, progress)
    t1 = time.perf_counter()
    cts = red.finish(dose, t0)
    n = job.n_tasks
    for ct in cts.values():
        ct.meta["dask"] = {"tasks": n, "angles_per_task": angles_per_task, "reused_tasks": n_reused}
    return cts, [StageStats("ct", n, n - n_reused, n_reused, t1 - t0, config.n_protons)]


def run_volume(client: Client, config: VolumeConfig, out: str | Path, *, angles_per_task: int = 1,
               resume: bool = True, progress: Progress | None = None) -> tuple[CTVolume, list[StageStats]]:
    """The volume of ``config`` on ``client`` (the bytes of :func:`ppnn.imaging.volume.make_volume`; RTK runs
    here), task partials in ``out/partials``; returns (volume, stage figures); ``meta["dask"]`` records the tasks."""
    t0 = time.perf_counter()
    job = CTJob.make(config, [config.ct.method], angles_per_task)
    tables = volume_tables(config)
    setup = volume_setup(config, tables=tables)
    m = config.ct.method
    stack = np.zeros((config.ct.n_angles, config.n_v, config.ct.n_u))
    book = {"protons_exited": 0, "protons_kept": {m: 0}, "simulation_time_s": 0.0, "binning_time_s": {m: 0.0},
            "protons_missing_hull": {m: 0}, "grid": tables.grid}

    def take(part: Partial) -> None:  # a partial without "missing": written before volumes took a hull (none)
        stack[part["angle"]] = _floats(part["projection_bits"])  # each projection in its place: no sum
        sec = _floats(part["seconds_bits"])
        add_projection_book(book, {"protons_exited": int(part["n_exited"].sum()),
                                   "simulation_time_s": float(sec[:, 0].sum()),
                                   "protons_kept": {m: int(part["kept"].sum())},
                                   "protons_missing_hull": {m: int(part["missing"].sum()) if "missing" in part else 0},
                                   "binning_time_s": {m: float(sec[:, 1].sum())}})

    n_reused = _run_tasks(client, job, out, volume_task, take, resume, progress)
    t1 = time.perf_counter()
    vol = volume_from_projections(setup, {m: stack}, book, t0)[m]
    n = job.n_tasks
    vol.meta["dask"] = {"tasks": n, "angles_per_task": angles_per_task, "reused_tasks": n_reused}
    return vol, [StageStats("volume", n, n - n_reused, n_reused, t1 - t0, config.ct.n_protons)]
