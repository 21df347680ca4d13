"""Per-block building blocks of :func:`ppnn.eval.evaluation.evaluate_trackset`.

:func:`endpoint_deviations` reads the (N,) measured quantities of every track
that the sigma cuts and the deviation figures use; :class:`BinnedSums` keeps the
squared errors of one cut definition binned by sigma score, with their Poisson
bootstrap sums, accumulated block by block
(:func:`ppnn.eval._accumulate.accumulate_block`) with the paired Poisson
weights of :func:`bootstrap_weights`.  Shapes: N tracks, P planes,
G groups of the cut definition, J+1 score bins, B bootstrap replicates.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.eval._accumulate import accumulate_block, count_weights, rmse_plan
from ppnn.eval.cuts import SigmaCut
from ppnn.eval.stats import poisson_bootstrap_weights
from ppnn.reco.measured import MEASURED_INPUT_MAP
from ppnn.reco.pipeline import ANGLE_FIELDS, iter_track_chunks, plane_columns

__all__ = ["BinnedSums", "endpoint_deviations", "bootstrap_weights", "WEIGHT_BLOCK", "BOOTSTRAP"]

#: how the bootstrap is made (recorded with every result)
BOOTSTRAP = ("Poisson(1) weight per track and replicate (tracks [4096 q, 4096 (q + 1)) drawn from "
             "numpy default_rng([seed, q])), paired across methods, percentile interval")

#: tracks per block of bootstrap weights (one generator per block: see bootstrap_weights)
WEIGHT_BLOCK = 4096


def bootstrap_weights(seed: int, start: int, stop: int, n_boot: int) -> np.ndarray:
    """Poisson(1) bootstrap weights (n_boot, stop - start) float32 of tracks ``start..stop-1``.

    Track ``i``'s column comes from block ``q = i // WEIGHT_BLOCK``, drawn with
    ``numpy.random.default_rng([seed, q])`` by
    :func:`ppnn.eval.stats.poisson_bootstrap_weights`: the same for any ``start``/``stop``.
    """
    out = np.empty((n_boot, stop - start), dtype=np.float32)
    for q in range(start // WEIGHT_BLOCK, (stop - 1) // WEIGHT_BLOCK + 1 if stop > start else 0):
        b0 = q * WEIGHT_BLOCK
        w = poisson_bootstrap_weights(WEIGHT_BLOCK, n_boot, np.random.default_rng([int(seed), q]))
        lo, hi = max(start, b0), min(stop, b0 + WEIGHT_BLOCK)
        out[:, lo - start:hi - start] = w[:, lo - b0:hi - b0]
    return out


#: measured field of each deviation input (a scanner's track set is cut on what it measured)
_MEASURED = {"theta_in_rad": MEASURED_INPUT_MAP["theta_in_rad"], "theta_out_rad": MEASURED_INPUT_MAP["theta_out_rad"],
             "phi_in_rad": MEASURED_INPUT_MAP["phi_in_rad"], "phi_out_rad": MEASURED_INPUT_MAP["phi_out_rad"],
             "energy_out_MeV": MEASURED_INPUT_MAP["energy_out_MeV"]}
_MEASURED_POS = {k: MEASURED_INPUT_MAP[k] for k in ("x_in_mm", "x_out_mm", "y_in_mm", "y_out_mm")}


def endpoint_deviations(tracks: Any, n: int, p: int, chunk: int, measured: bool) -> dict[str, np.ndarray]:
    """The measured (N,) quantities of every track: deviations (float32) of the cut and the figures.

    ``energy_out_MeV`` (MeV), ``dtheta_rad``, ``dphi_rad`` (rad), ``dx_mm``, ``dy_mm``
    (exit minus entry position, mm), read block by block; from the scanner's
    measured fields when ``measured``, else from the true face values.
    """
    dev = {k: np.empty(n, dtype=np.float32) for k in ("energy_out_MeV", "dtheta_rad", "dphi_rad", "dx_mm", "dy_mm")}
    names = {k: (_MEASURED[k] if measured else k) for k in (*ANGLE_FIELDS, "energy_out_MeV")}
    for axis in ("x", "y"):
        shape = () if hasattr(tracks, "read_plane_columns") else np.shape(getattr(tracks, f"{axis}_mm"))
        if shape and (len(shape) != 2 or shape[1] != p):  # a reader has checked its shapes on opening
            raise PPNNError(f"evaluate_trackset: {axis}_mm rows have shape {tuple(shape[1:])}, expected ({p},)")
        if not measured:  # the exit minus the entry column only: not the (N, P) array
            faces = np.asarray(plane_columns(tracks, f"{axis}_mm", (0, -1)), np.float64)
            dev[f"d{axis}_mm"][:] = faces[:, 1] - faces[:, 0]
    fields = (*names.values(), *(_MEASURED_POS.values() if measured else ()))
    for s, c in iter_track_chunks(tracks, chunk, fields):
        e = s + c[fields[0]].shape[0]
        if measured:
            for axis in ("x", "y"):
                dev[f"d{axis}_mm"][s:e] = (np.asarray(c[_MEASURED_POS[f"{axis}_out_mm"]], np.float64)
                                           - np.asarray(c[_MEASURED_POS[f"{axis}_in_mm"]], np.float64))
        dev["dtheta_rad"][s:e] = (np.asarray(c[names["theta_out_rad"]], np.float64)
                                  - np.asarray(c[names["theta_in_rad"]], np.float64))
        dev["dphi_rad"][s:e] = (np.asarray(c[names["phi_out_rad"]], np.float64)
                                - np.asarray(c[names["phi_in_rad"]], np.float64))
        dev["energy_out_MeV"][s:e] = c[names["energy_out_MeV"]]
    return dev



class BinnedSums:
    """The binned sums of one cut definition, accumulated block by block
    (:func:`ppnn.eval._accumulate.accumulate_block`)."""

    def __init__(self, cut: SigmaCut, dev: Mapping[str, np.ndarray], edges: np.ndarray, methods: Sequence[str],
                 n_boot: int, p: int) -> None:
        self.cut = cut
        self.score = cut.score(dev)
        # one group: the score itself (the one-group evaluation's array); two: x and y scores
        self.group_score = (self.score[None, :] if not cut.definition.per_projection
                            else cut.projection_scores(dev))
        g, nbins = self.group_score.shape[0], edges.size + 1
        # (e_{j-1}, e_j] -> j; > max or inf -> J
        self.bins = np.searchsorted(edges, self.group_score, side="left")
        self.bin_count = np.stack([np.bincount(b, minlength=nbins) for b in self.bins]).astype(np.int64)
        self.bin_sq = {m: np.zeros((g, nbins, p), dtype=np.float64) for m in methods}
        self.boot_acc = {m: np.zeros((g, nbins, n_boot, p), dtype=np.float64) for m in methods}
        self.boot_count = np.zeros((g, nbins, n_boot), dtype=np.float64)
        self._block_sq = np.zeros((g, nbins, p), dtype=np.float64)
        self._plan = rmse_plan(p)
        self._block_bins = self.bins[:, :0]
        self._w = np.zeros((n_boot, 0), dtype=np.float32)
        self._scratch: np.ndarray | None = None  # accumulate_block's squared errors, reused block to block

    def start_block(self, s: int, e: int, w: np.ndarray) -> None:
        """Take the block's score bins and bootstrap weights (B, c); add the weight totals per bin."""
        self._block_bins = np.ascontiguousarray(self.bins[:, s:e])
        self._w = w
        count_weights(self._block_bins, w, self.boot_count)

    def add(self, method: str, px: np.ndarray, py: np.ndarray, xt: np.ndarray, yt: np.ndarray,
            rmse_x: np.ndarray, rmse_y: np.ndarray) -> None:
        """Add one method's block: predictions and truth (c, P) mm; writes the per-track RMSE (c,)."""
        self._block_sq.fill(0.0)
        self._scratch = accumulate_block(px, py, xt, yt, self._block_bins, self._w, rmse_x, rmse_y,
                                         self._block_sq, self.boot_acc[method], self._plan, self._scratch)
        # the block's bin sums added to the totals (the order of the numpy evaluation, bit for bit)
        self.bin_sq[method] += self._block_sq
