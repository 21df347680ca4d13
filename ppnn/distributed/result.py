"""The final result of a scan: RMSE per depth with a bootstrap interval, from the exact sums.

:func:`finalize` turns the reduced integer partial (``sq_fixed`` (G, P), ``count`` (G,),
and the simulation totals when the job simulated) into :class:`ScanResult`:

* ``RMSE(z_k) = sqrt(T_k / 2**SQ_BITS / N)`` with ``T_k`` the exact total (a Python
  int, converted to float once), the definition of :mod:`ppnn.eval.metrics`;
* bootstrap replicate ``b``: ``sqrt(sum_g w_bg S_gk / 2**SQ_BITS / sum_g w_bg n_g)``
  with the counter-based Poisson weights :func:`ppnn.distributed.exact.poisson_weights`,
  computed as an exact int64 product when it cannot overflow (else in float64,
  recorded); the interval is :func:`ppnn.eval.stats.percentile_ci`.

Every number is a deterministic function of the integers, which are the same for any
chunking and any cluster, so the files are too.  :meth:`ScanResult.save` writes
``result.safetensors`` (arrays and the deterministic metadata) and ``result.json``
(the same as text), both atomically; timings go to a separate ``run.json``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load_file, save_file

from ppnn.core.errors import PPNNError
from ppnn.distributed.exact import INV_BITS, POISSON_CAP, SQ_BITS, exact_column_totals, poisson_weights
from ppnn.distributed.jobs import BinSpec
from ppnn.distributed.partials import Partial
from ppnn.eval.stats import percentile_ci
from ppnn.io.atomic import atomic_path, write_json_atomic

__all__ = ["RESULT_FORMAT", "ScanResult", "finalize", "load_result"]

RESULT_FORMAT = "ppnn-scan-result"


@dataclass(frozen=True, eq=False)
class ScanResult:
    """RMSE per depth of a scan and the exact sums behind it.

    Attributes
    ----------
    z_mm : (P,) float64
        Plane depths, mm.
    rmse_mm, ci_lo_mm, ci_hi_mm : (P,) float64
        RMSE per depth (x and y pooled) and its bootstrap percentile interval, mm
        (NaN interval with ``n_boot = 0``).
    replicates_mm : (B, P) float64
        Bootstrap replicates of the RMSE per depth, mm.
    sq_fixed : (G, P) int64
        Per-group sums of the fixed-point pooled squared errors (``2**-SQ_BITS`` mm^2).
    count : (G,) int64
        Tracks per bootstrap group.
    sim : dict of int64 arrays
        ``n_started``, ``n_kept``, ``nuclear``, ``inv_fixed`` when the job simulated (else empty).
    meta : dict
        Deterministic provenance (input content, method, estimator, backend, bootstrap).
    """

    z_mm: np.ndarray
    rmse_mm: np.ndarray
    ci_lo_mm: np.ndarray
    ci_hi_mm: np.ndarray
    replicates_mm: np.ndarray
    sq_fixed: np.ndarray
    count: np.ndarray
    sim: dict[str, np.ndarray]
    meta: dict[str, Any]

    @property
    def n_tracks(self) -> int:
        """Tracks binned."""
        return int(self.count.sum())

    @property
    def mean_interior_rmse_mm(self) -> float:
        """Mean of the RMSE over the interior planes, mm."""
        return float(np.mean(self.rmse_mm[1:-1])) if self.rmse_mm.size > 2 else float(np.mean(self.rmse_mm))

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything as named arrays (the content of ``result.safetensors``)."""
        out = {"z_mm": self.z_mm, "rmse_mm": self.rmse_mm, "ci_lo_mm": self.ci_lo_mm, "ci_hi_mm": self.ci_hi_mm,
               "replicates_mm": self.replicates_mm, "sq_fixed": self.sq_fixed, "count": self.count}
        out.update({f"sim_{k}": v for k, v in self.sim.items()})
        return {k: np.ascontiguousarray(v) for k, v in out.items()}

    def to_json_dict(self) -> dict[str, Any]:
        """The table and provenance as JSON (no timing: equal jobs give equal text)."""
        def f(a: np.ndarray) -> list[float | None]:
            return [None if not np.isfinite(v) else float(v) for v in a]

        d: dict[str, Any] = {"format": RESULT_FORMAT, "version": 1, "n_tracks": self.n_tracks,
                             "mean_interior_rmse_mm": self.mean_interior_rmse_mm, "z_mm": f(self.z_mm),
                             "rmse_mm": f(self.rmse_mm), "ci_lo_mm": f(self.ci_lo_mm), "ci_hi_mm": f(self.ci_hi_mm),
                             "meta": self.meta}
        if self.sim:
            d["simulation_totals"] = {k: [int(x) for x in v] for k, v in self.sim.items() if k != "inv_fixed"}
            d["simulation_totals"]["mean_inv_beta2p2_MeV2"] = self.mean_inv_beta2p2_MeV2().tolist()
        return d

    def mean_inv_beta2p2_MeV2(self) -> np.ndarray:
        """(P,) mean 1/(beta^2 p^2) of the kept protons, MeV^-2 (simulated scans)."""
        if not self.sim:
            raise PPNNError("this result did not simulate its tracks")
        k = int(self.sim["n_kept"][0])
        return np.array([float(v) for v in self.sim["inv_fixed"]]) / 2.0**INV_BITS / max(k, 1)

    def save(self, folder: str | os.PathLike) -> tuple[Path, Path]:
        """Write ``result.safetensors`` and ``result.json`` into ``folder`` atomically."""
        folder = Path(folder)
        st = folder / "result.safetensors"
        text = json.dumps(self.meta, sort_keys=True, separators=(",", ":"))
        with atomic_path(st, suffix=".safetensors.tmp") as tmp:
            save_file(self.arrays(), str(tmp), metadata={"ppnn_result": text})
        js = write_json_atomic(folder / "result.json", self.to_json_dict(), sort_keys=True)
        return st, js


def finalize(total: Partial, z_mm: np.ndarray, bins: BinSpec, meta: dict[str, Any]) -> ScanResult:
    """The :class:`ScanResult` of a reduced partial (see the module docstring)."""
    sq = np.asarray(total["sq_fixed"], np.int64)
    cnt = np.asarray(total["count"], np.int64)
    n = int(cnt.sum())
    if n == 0:
        raise PPNNError("the scan binned no tracks")
    tot = exact_column_totals(sq)  # exact, Python ints
    scale = 2.0**SQ_BITS
    rmse = np.sqrt(np.array([float(t) for t in tot]) / scale / n)
    w = poisson_weights(bins.seed, bins.n_groups, bins.n_boot)  # (B, G)
    exact_product = max(tot) * POISSON_CAP < 2**63 and n * POISSON_CAP < 2**63
    if exact_product:
        num = (w @ sq).astype(np.float64)  # int64 product: exact (bounded above)
        den = (w @ cnt).astype(np.float64)
    else:  # pragma: no cover - more than 2^63 / 12 fixed-point units in one column
        num = w.astype(np.float64) @ sq.astype(np.float64)
        den = w.astype(np.float64) @ cnt.astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        reps = np.sqrt(num / scale / den[:, None]) if bins.n_boot else np.zeros((0, sq.shape[1]))
    if bins.n_boot:
        lo, hi = percentile_ci(reps, bins.ci, axis=0)
    else:
        lo = hi = np.full(sq.shape[1], np.nan)
    sim = {k: np.asarray(total[k], np.int64) for k in ("n_started", "n_kept", "nuclear", "inv_fixed") if k in total}
    meta = {**meta, "format": RESULT_FORMAT, "version": 1, "sq_bits": SQ_BITS, "bootstrap": bins.to_json_dict(),
            "bootstrap_product": "exact int64" if exact_product else "float64"}
    return ScanResult(np.asarray(z_mm, np.float64), rmse, np.asarray(lo, np.float64), np.asarray(hi, np.float64),
                      np.asarray(reps, np.float64), sq, cnt, sim, meta)


def load_result(path: str | os.PathLike) -> ScanResult:
    """Read ``result.safetensors`` (a file or its folder)."""
    p = Path(path)
    if p.is_dir():
        p = p / "result.safetensors"
    try:
        a = load_file(str(p))
        with safe_open(str(p), "np") as fh:
            meta = json.loads((fh.metadata() or {})["ppnn_result"])
    except (OSError, SafetensorError, ValueError, KeyError) as exc:
        raise PPNNError(f"{p}: not a readable scan result ({exc})") from None
    sim = {k[4:]: v for k, v in a.items() if k.startswith("sim_")}
    return ScanResult(a["z_mm"], a["rmse_mm"], a["ci_lo_mm"], a["ci_hi_mm"], a["replicates_mm"], a["sq_fixed"],
                      a["count"], sim, meta)
