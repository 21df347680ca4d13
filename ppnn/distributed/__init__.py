"""Distributed scans on Dask (dask.distributed): simulate, reconstruct, bin, reduce, result.

The same job on one worker or a hundred gives the same bytes: every sum is an exact
fixed-point integer sum (:mod:`ppnn.distributed.exact`), every random number comes from a
counter-based stream of the proton or bootstrap group it belongs to, and the reduction
is a fixed pairwise tree.  See ``docs/distributed.md``.

* :mod:`ppnn.distributed.cluster` - an embedded ``LocalCluster`` or any scheduler;
* :mod:`ppnn.distributed.sources` - track files and chunked track stores, cut into tasks;
* :mod:`ppnn.distributed.jobs` - validated job specifications and fingerprints;
* :mod:`ppnn.distributed.tasks` - the functions the workers run;
* :mod:`ppnn.distributed.backend` - the estimator step on the CPU or on CUDA;
* :mod:`ppnn.distributed.partials`, :mod:`ppnn.distributed.result` - partial sums and the final result;
* :mod:`ppnn.distributed.stages` - the stage machinery: chunk tasks, their partial files, the
  manifest, the reduction tree (resumable, with progress callbacks);
* :mod:`ppnn.distributed.scan_job` - the stages of a scan (simulate, reconstruct+bin, reduce, result);
* :mod:`ppnn.distributed.radiograph_job` - a radiograph's partial sums, chunk by chunk.
"""

__all__: list[str] = []
