"""Training of the PPNN: data preparation, recipes, the loop, early stopping.

x (with theta) and y (with phi) of every track are two samples of one network,
as in the study.  The train/validation split (80/20 by default) is made by
*track*, so the x and y samples of a track are on the same side.  Inputs and
outputs are standardised with statistics of the training split; the loss is the
MSE in those normalised units (``train_loss``, ``val_loss`` in the history) and
is also reported in mm^2 (``train_mse_mm2``, ``val_mse_mm2``: the mean over
samples and interior planes of the squared error in mm).  ``train_loss`` is the
running mean over the epoch's batches (weights change during the epoch);
``val_loss`` is evaluated after the epoch.

Recipes: :data:`ppnn.nn.training_config.RECIPES` (``paper``, the study's; ``fast``, the
default).  Data are held as contiguous float32 tensors, shuffled by an index
permutation per epoch.

Early stopping (``patience``) and a time limit are available for every recipe;
the best validation epoch's weights are always restored.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ppnn.core.errors import PPNNError
from ppnn.nn.epochs import column_stats, make_schedulers, run_epochs, torch_threads
from ppnn.nn.modelio import META_FILE, save_model
from ppnn.nn.network import PPNN, PPNNConfig, feature_matrix
from ppnn.nn.plus_training import train_plus
from ppnn.nn.training_config import ARCHS, RECIPES, SCHEDULES, TrainConfig, TrainResult
from ppnn.nn.training_data import (TrainingData, load_training_data, split_tracks, training_data_from_arrays,
                                   training_data_from_trackset)

# RECIPES ... training_data_from_trackset are re-exported (they live in ppnn.nn.training_config
# and ppnn.nn.training_data), so ``ppnn.nn.training`` stays the one entry point of training
__all__ = [
    "RECIPES",
    "SCHEDULES",
    "ARCHS",
    "TrainConfig",
    "TrainingData",
    "TrainResult",
    "training_data_from_arrays",
    "training_data_from_trackset",
    "load_training_data",
    "split_tracks",
    "train",
    "train_to_dir",
]


def _epoch_functions(net: PPNN, opt: torch.optim.Optimizer, plateau: Any, x_tr: torch.Tensor, y_tr: torch.Tensor,
                     x_va: torch.Tensor, y_va: torch.Tensor, out_var: torch.Tensor,
                     eval_batch: int) -> dict[str, Callable]:
    """``start_epoch``, ``train_batch`` and ``end_epoch`` of :func:`ppnn.nn.epochs.run_epochs` for the PPNN.

    The loss of a batch: the MSE in normalised units; the history row: train and
    validation loss (normalised) and MSE (mm^2, via ``out_var`` (O,) mm^2), lr, time and
    samples.  ``plateau`` (or None) steps on ``val_loss``.
    """
    device = y_tr.device
    n_out = y_tr.shape[1]
    acc = torch.zeros(n_out, dtype=torch.float32, device=device)  # the epoch's sums of squared errors

    def evaluate() -> tuple[float, float]:
        acc_va = torch.zeros(n_out, dtype=torch.float64, device=device)
        net.eval()
        with torch.no_grad():
            for s in range(0, x_va.shape[0], eval_batch):
                acc_va += (net(x_va[s : s + eval_batch]) - y_va[s : s + eval_batch]).square().sum(0)
        denom = x_va.shape[0] * n_out
        return float(acc_va.sum()) / denom, float((acc_va * out_var).sum()) / denom

    def start_epoch() -> None:
        acc.zero_()

    def train_batch(idx: torch.Tensor) -> torch.Tensor:
        sq = (net(x_tr[idx]) - y_tr[idx]).square()  # (B, O)
        acc.add_(sq.detach().sum(0))
        return sq.mean()

    def end_epoch(epoch: int, n_seen: int, t_train: float) -> dict:
        train_loss = float(acc.sum()) / (n_seen * n_out)
        train_mm2 = float((acc.double() * out_var).sum()) / (n_seen * n_out)
        val_loss, val_mm2 = evaluate()
        if plateau is not None:
            plateau.step(val_loss)
        return {"epoch": epoch, "train_loss": train_loss, "val_loss": val_loss, "train_mse_mm2": train_mm2,
                "val_mse_mm2": val_mm2, "lr": opt.param_groups[0]["lr"],
                "time_s": round(time.perf_counter() - t_train, 3), "samples": int(n_seen)}

    return {"start_epoch": start_epoch, "train_batch": train_batch, "end_epoch": end_epoch}


def train(
    data: TrainingData,
    config: TrainConfig = TrainConfig(),
    *,
    on_epoch: Callable[[int, float, float], bool | None] | None = None,
    progress: bool = True,
    baseline_operator: np.ndarray | None = None,
) -> TrainResult:
    """Train a PPNN (or, with ``config.arch = "ppnn-plus"``, a PPNN+) on ``data``.

    Parameters
    ----------
    data : TrainingData
    config : TrainConfig
    on_epoch : callable(epoch, train_loss, val_loss), optional
        Called after every epoch (1-based) with the normalised losses; return ``False``
        to stop training (the best weights are kept).
    progress : bool
        Show a tqdm progress bar on stderr.
    baseline_operator : (3, P-2) array, optional
        PPNN+ with ``baseline="mlp"``: :func:`ppnn.nn.plus.mlp_baseline_operator`.

    Returns
    -------
    TrainResult
        The network with the weights of the best validation epoch restored.
    """
    if config.arch == "ppnn-plus":
        return train_plus(data, config, baseline_operator=baseline_operator, on_epoch=on_epoch, progress=progress)

    t0 = time.perf_counter()
    with torch_threads(config.num_threads) as threads:
        device = torch.device(config.device)
        n_tracks = data.n_tracks if config.max_tracks is None else min(data.n_tracks, int(config.max_tracks))
        n_proj = data.n_samples // data.n_tracks
        keep = (np.arange(n_tracks)[None, :] + data.n_tracks * np.arange(n_proj)[:, None]).ravel()
        train_idx, val_idx, n_train_t, n_val_t = split_tracks(n_tracks, n_proj, config.val_fraction, config.seed)
        train_idx, val_idx = keep[train_idx], keep[val_idx]

        feats = feature_matrix(config.features, data.pos_in_mm, data.ang_in_rad, data.pos_out_mm, data.ang_out_rad)
        x_tr, y_tr = feats[train_idx], data.offsets_mm[train_idx]  # (S_tr, F), (S_tr, O) copies
        x_va, y_va = feats[val_idx], data.offsets_mm[val_idx]
        in_mean, in_std = column_stats(x_tr)
        for a in (x_tr, x_va):
            a -= in_mean.astype(np.float32)
            a /= in_std.astype(np.float32)
        out_linear = None
        if config.linear_baseline:
            # least-squares linear map of the normalised inputs (mean 0) to the offsets
            xd = x_tr.astype(np.float64)
            out_linear = np.linalg.solve(xd.T @ xd, xd.T @ (y_tr - y_tr.mean(axis=0)))  # (F, O) mm
            for a, b in ((y_tr, x_tr), (y_va, x_va)):
                a -= (b @ out_linear.astype(np.float32))
        out_mean, out_std = column_stats(y_tr)
        for a in (y_tr, y_va):
            a -= out_mean.astype(np.float32)
            a /= out_std.astype(np.float32)
        x_tr, y_tr, x_va, y_va = (torch.from_numpy(a).to(device) for a in (x_tr, y_tr, x_va, y_va))
        out_var = torch.from_numpy(out_std**2).to(device)  # (O,) float64, mm^2

        gen = torch.Generator().manual_seed(int(config.seed))
        net_cfg = PPNNConfig(features=config.features, hidden=config.hidden, n_outputs=len(data.z_mm) - 2,
                             linear_baseline=config.linear_baseline)
        net = PPNN(net_cfg, generator=gen)
        net.set_normalisation(*(torch.from_numpy(v.astype(np.float32)) for v in (in_mean, in_std, out_mean, out_std)))
        if out_linear is not None:
            net.set_linear_baseline(torch.from_numpy(out_linear.astype(np.float32)))
        net.to(device)
        opt = torch.optim.Adam(net.parameters(), lr=config.lr)
        n_tr = x_tr.shape[0]
        sched, plateau = make_schedulers(opt, config, math.ceil(n_tr / config.batch_size))
        prep_s = time.perf_counter() - t0

        epoch_fns = _epoch_functions(net, opt, plateau, x_tr, y_tr, x_va, y_va, out_var, config.eval_batch_size)
        run = run_epochs(
            net, config, n_train=n_tr, gen=gen, device=device, opt=opt, sched=sched, **epoch_fns, score="val_loss",
            improved=lambda v, best, _epoch: v < best * (1 - config.min_delta),
            postfix=lambda r: {"train": f"{r['train_loss']:.4g}", "val": f"{r['val_loss']:.4g}",
                               "val_mm2": f"{r['val_mse_mm2']:.4g}"},
            desc=f"train ppnn ({config.recipe})", progress=progress, on_epoch=on_epoch)
        if run.best_epoch == 0:
            raise PPNNError("training diverged in the first epoch (val_loss is not finite): lower the learning rate")
        best = run.history[run.best_epoch - 1]
        net.load_state_dict(run.best_state)
        net.to("cpu").eval()
        return TrainResult(
            net=net, history=run.history, best_epoch=run.best_epoch, best_val_loss=best["val_loss"],
            best_val_mse_mm2=best["val_mse_mm2"], epochs_run=len(run.history), stopped=run.stopped,
            train_time_s=run.train_time_s, prep_time_s=prep_s, n_train_samples=int(n_tr),
            n_val_samples=int(x_va.shape[0]), n_train_tracks=n_train_t, n_val_tracks=n_val_t, num_threads=threads,
            config=config,
        )


def train_to_dir(
    tracks: str | os.PathLike | TrainingData,
    out_dir: str | os.PathLike,
    config: TrainConfig = TrainConfig(),
    *,
    on_epoch: Callable[[int, float, float], bool | None] | None = None,
    progress: bool = True,
    overwrite: bool = False,
    baseline_operator: np.ndarray | None = None,
) -> tuple[Path, TrainResult]:
    """Load the tracks (file or :class:`TrainingData`), train, and save the model directory.

    The model directory gets ``model.safetensors``, ``meta.json`` (with training-data
    provenance, recipe, wall time and validation loss) and ``history.json``.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        what = "model" if (out_dir / META_FILE).exists() else "non-empty directory"
        raise PPNNError(f"output {what} {out_dir} already exists (use --overwrite to replace a model)")
    t0 = time.perf_counter()
    data = tracks if isinstance(tracks, TrainingData) else load_training_data(tracks, max_tracks=config.max_tracks)
    load_s = time.perf_counter() - t0
    result = train(data, config, on_epoch=on_epoch, progress=progress, baseline_operator=baseline_operator)
    summary = result.summary() | {"load_time_s": round(load_s, 3)}
    best = result.history[result.best_epoch - 1]
    validation = {
        "loss_normalised": result.best_val_loss,
        "mse_mm2": result.best_val_mse_mm2,
        "rmse_mm": math.sqrt(result.best_val_mse_mm2),
        "train_loss_normalised": best["train_loss"],
        "epoch": result.best_epoch,
    } | dict(getattr(result, "extra_validation", {}))  # PPNN+: NLL, sigma coverage and calibration
    training_data = dict(data.provenance) | {
        "n_tracks_used": result.n_train_tracks + result.n_val_tracks,
        "split_seed": result.config.seed,
        "val_fraction": result.config.val_fraction,
    }
    save_model(
        out_dir, result.net, z_mm=data.z_mm, energy_MeV=data.energy_MeV, phantom=data.phantom,
        physics=data.physics, training_data=training_data, training=summary, validation=validation,
        history=result.history, overwrite=overwrite,
    )
    return out_dir, result

