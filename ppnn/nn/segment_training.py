"""Training of the segment network (:mod:`ppnn.nn.segment_net`) from prepared samples.

The samples come from :mod:`ppnn.reco.segment_samples` (Monte Carlo tracks through a seeded
family of random objects, the MLP of each segment as the baseline): raw features (S, 7) and
targets ``r = (x_true - x_MLP) / scale_mm`` (S, K) on the normalised grid, samples ordered
``b * n_tracks + t`` (projection b = x, y of track t).  The loop, the loss (MSE of the
correction plus the Gaussian NLL of the log-sigma with the mean held fixed), the per-depth
shrinkage of the correction and the per-depth sigma calibration to 68.27 % coverage are those
of PPNN+ (:mod:`ppnn.nn.plus_training`), the split by track that of the PPNN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ppnn.core.errors import PPNNError
from ppnn.nn.epochs import column_stats, make_schedulers, run_epochs, torch_threads
from ppnn.nn.plus_training import fit_mu_scale, fit_sigma_scale, plus_epoch_functions
from ppnn.nn.segment_net import SegmentNet, SegmentNetConfig
from ppnn.nn.training_config import TrainConfig
from ppnn.nn.training_data import split_tracks

__all__ = ["SegmentTrainResult", "train_segment"]


@dataclass
class SegmentTrainResult:
    """The trained network (best validation epoch, scales fitted), its history and validation figures."""

    net: SegmentNet
    history: list[dict]
    best_epoch: int
    train_time_s: float
    n_train_samples: int
    n_val_samples: int
    validation: dict


def _check(features: np.ndarray, targets: np.ndarray, n_tracks: int) -> None:
    if features.ndim != 2 or targets.ndim != 2 or features.shape[0] != targets.shape[0]:
        raise PPNNError(f"segment training: features (S, F) and targets (S, K) expected, got {features.shape}, "
                        f"{targets.shape}")
    if features.shape[0] != 2 * int(n_tracks):
        raise PPNNError(f"segment training: {features.shape[0]} samples for {n_tracks} tracks (2 per track expected)")
    if not (np.isfinite(features).all() and np.isfinite(targets).all()):
        raise PPNNError("segment training: NaN or inf in the samples")


def train_segment(features: np.ndarray, targets: np.ndarray, n_tracks: int, config: TrainConfig, *,
                  progress: bool = True) -> SegmentTrainResult:
    """Train a :class:`SegmentNet`; ``config`` gives the recipe (epochs, batch, lr, schedule, time
    limit, seed, validation fraction, threads, trunk widths ``hidden``)."""
    _check(features, targets, n_tracks)
    with torch_threads(config.num_threads):
        tr, va, _n_tr_t, _n_va_t = split_tracks(int(n_tracks), 2, config.val_fraction, config.seed)
        x_tr, y_tr = features[tr].astype(np.float32), targets[tr].astype(np.float32)
        x_va, y_va = features[va].astype(np.float32), targets[va].astype(np.float32)
        in_mean, in_std = column_stats(x_tr)
        for a in (x_tr, x_va):
            a -= in_mean.astype(np.float32)
            a /= in_std.astype(np.float32)
        x_tr, y_tr, x_va, y_va = (torch.from_numpy(np.ascontiguousarray(a)) for a in (x_tr, y_tr, x_va, y_va))
        gen = torch.Generator().manual_seed(int(config.seed))
        net = SegmentNet(SegmentNetConfig(hidden=config.hidden, n_outputs=targets.shape[1]), generator=gen)
        with torch.no_grad():
            net.in_mean.copy_(torch.from_numpy(in_mean.astype(np.float32)))
            net.in_std.copy_(torch.from_numpy(in_std.astype(np.float32)))
        opt = torch.optim.Adam(net.parameters(), lr=config.lr)
        sched, plateau = make_schedulers(opt, config, math.ceil(x_tr.shape[0] / config.batch_size))
        fns = plus_epoch_functions(net, opt, plateau, x_tr, y_tr, x_va, y_va, torch.ones(targets.shape[1],
                                   dtype=torch.float64), config.eval_batch_size)
        run = run_epochs(
            net, config, n_train=x_tr.shape[0], gen=gen, device=torch.device("cpu"), opt=opt, sched=sched, **fns,
            score="val_objective",
            improved=lambda v, best, best_epoch: best_epoch == 0 or v < best - config.min_delta * max(abs(best), 1.0),
            postfix=lambda r: {"val": f"{r['val_loss']:.4g}", "nll": f"{r['val_nll']:.4g}"},
            desc="train ppnn-plus segments", progress=progress, on_epoch=None)
        if run.best_epoch == 0:
            raise PPNNError("segment training diverged in the first epoch: lower the learning rate")
        net.load_state_dict(run.best_state)
        net.eval()
        alpha = fit_mu_scale(net, x_va, y_va, batch=config.eval_batch_size)
        with torch.no_grad():
            net.mu_scale.copy_(torch.from_numpy(alpha.astype(np.float32)))
        scale, before = fit_sigma_scale(net, x_va, y_va, batch=config.eval_batch_size)
        with torch.no_grad():
            net.sigma_scale.copy_(torch.from_numpy(scale.astype(np.float32)))
        best = run.history[run.best_epoch - 1]
        validation = {"val_mse_normalised": best["val_loss"], "val_nll_normalised": best["val_nll"],
                      "coverage_1sigma_uncalibrated": float(before.mean()),
                      "mu_scale_min": float(alpha.min()), "mu_scale_mean": float(alpha.mean()),
                      "sigma_scale_min": float(scale.min()), "sigma_scale_max": float(scale.max())}
        return SegmentTrainResult(net=net, history=run.history, best_epoch=run.best_epoch,
                                  train_time_s=run.train_time_s, n_train_samples=int(x_tr.shape[0]),
                                  n_val_samples=int(x_va.shape[0]), validation=validation)

