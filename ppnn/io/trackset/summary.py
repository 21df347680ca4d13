"""A chunked summary of a track-set file (counts, moments, nuclear codes) that never holds the whole file.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from ppnn.io.trackset.reader import open_trackset
from ppnn.io.trackset.schema import NUCLEAR_CODES
from ppnn.io.trackset.checks import check_values

__all__ = [
    "summarize_trackset",
]


class _Moments:
    """Streaming count/mean/M2/min/max (Chan et al. parallel combination)."""

    def __init__(self) -> None:
        self.n, self.mean, self.m2 = 0, 0.0, 0.0
        self.lo, self.hi = math.inf, -math.inf

    def add(self, a: np.ndarray) -> None:
        a = np.asarray(a, dtype=np.float64)
        if a.size == 0:
            return
        nb, mb = a.size, float(a.mean())
        m2b = float(((a - mb) ** 2).sum())
        n = self.n + nb
        d = mb - self.mean
        self.mean += d * nb / n
        self.m2 += m2b + d * d * self.n * nb / n
        self.n = n
        self.lo, self.hi = min(self.lo, float(a.min())), max(self.hi, float(a.max()))

    def result(self) -> dict[str, float | None]:
        if self.n == 0:
            return {"mean": None, "std": None, "min": None, "max": None}
        return {
            "mean": self.mean,
            "std": math.sqrt(self.m2 / self.n),
            "min": self.lo,
            "max": self.hi,
        }


def summarize_trackset(path: str | os.PathLike, *, chunk_size: int = 100_000) -> dict[str, Any]:
    """Counts, energy and angle statistics and nuclear fractions of a file, chunk by chunk.

    Memory is O(chunk_size) whatever the file size: the (N, P) positions are
    read only at the exit plane, block by block.

    Returns
    -------
    dict
        ``path``, ``n_tracks``, ``n_planes``, ``thickness_mm``, ``energy_MeV``,
        ``physics``, ``source``, ``seed``, ``protons_simulated``,
        ``fraction_kept`` (None if protons_simulated is 0), ``phantom``,
        ``energy_in_MeV`` / ``energy_out_MeV`` / ``theta_out_rad`` /
        ``phi_out_rad`` / ``x_out_mm`` / ``y_out_mm`` stats (mean, std, min, max),
        ``nuclear_counts`` and ``nuclear_fractions`` by code name, ``has_mean_inv_beta2p2``,
        ``interior_truth``, ``optional_fields`` and ``n_runs`` (distinct ``run_id``; None
        without ``run_id``).
    """
    stats_names = ("energy_in_MeV", "energy_out_MeV", "theta_out_rad", "phi_out_rad")
    with open_trackset(path) as r:
        mom = {k: _Moments() for k in (*stats_names, "x_out_mm", "y_out_mm")}
        counts = np.zeros(256, dtype=np.int64)
        runs: set[int] = set()
        p = r.n_planes
        for start in range(0, r.n_tracks, int(chunk_size)):
            sl = slice(start, min(start + int(chunk_size), r.n_tracks))
            block = r.read_fields(sl, (*stats_names, "nuclear"), row0=start)
            for k in stats_names:
                mom[k].add(block[k])
            for k, out in (("x_mm", "x_out_mm"), ("y_mm", "y_out_mm")):
                col = r._h5[k][sl, p - 1].astype(np.float32, copy=False)
                check_values(k, col, f"{r.path}: ", start)
                mom[out].add(col)
            counts += np.bincount(block["nuclear"].astype(np.int64), minlength=256)[:256]
            if "run_id" in r.optional_fields:
                runs.update(np.unique(r.read_fields(sl, ("run_id",), row0=start)["run_id"]).tolist())
        n = r.n_tracks
        ps = r.meta.protons_simulated
        return {
            "path": str(r.path),
            "n_tracks": n,
            "n_planes": p,
            "thickness_mm": float(r.z_mm[-1]),
            "energy_MeV": r.meta.energy_MeV,
            "physics": r.meta.physics,
            "source": r.meta.source,
            "seed": r.meta.seed,
            "protons_simulated": ps,
            "fraction_kept": (n / ps) if ps > 0 else None,
            "phantom": r.meta.phantom,
            **{k: m.result() for k, m in mom.items()},
            "nuclear_counts": {name: int(counts[c]) for c, name in NUCLEAR_CODES.items()},
            "nuclear_fractions": {name: (float(counts[c]) / n if n else None) for c, name in NUCLEAR_CODES.items()},
            "has_mean_inv_beta2p2": r.mean_inv_beta2p2_MeV2 is not None,
            "interior_truth": r.meta.interior_truth,
            "optional_fields": list(r.optional_fields),
            "n_runs": len(runs) if "run_id" in r.optional_fields else None,
            "software_version": r.meta.software_version,
            "extra": r.meta.extra,
        }
