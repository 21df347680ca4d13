"""Training of PPNN+ (:mod:`ppnn.nn.plus`): data, baseline, the loop, sigma calibration.

Called by :func:`ppnn.nn.training.train` for ``TrainConfig(arch="ppnn-plus")``; the
split by track, the recipes, the schedules, early stopping and the time limit are
those of :mod:`ppnn.nn.training` (same ``TrainConfig``, the one epoch loop of :mod:`ppnn.nn.epochs`).  What differs:

* **samples**: every track gives two, own = x (other = y) and own = y (other = x);
  the inputs are :func:`ppnn.nn.plus.plus_features` (both projections and the exit
  energy, which :class:`ppnn.nn.training_data.TrainingData` carries per track);
* **baseline**: ``config.baseline = "linear"`` fits the least-squares map of the own
  projection's ``(dx, theta_in, theta_out)`` to the offsets on the training split;
  ``"mlp"`` uses ``baseline_operator`` (3, P-2), the MLP operator's rows
  (:func:`ppnn.nn.plus.mlp_baseline_operator` of :func:`ppnn.reco.mlp.mlp_operator`,
  computed by the caller);
* **loss** per sample and plane, in units of the residual's training std:
  ``(mu - r)^2 + [0.5 (r - mu.detach())^2 exp(-2 s) + s]`` - the MSE for the path and
  the Gaussian negative log-likelihood for the log-sigma ``s`` with the mean held
  fixed.  The history has ``train_loss``/``val_loss`` (the normalised MSE, as for
  the PPNN), ``val_mse_mm2``, ``val_nll`` (normalised Gaussian NLL without the
  constant 0.5 ln 2 pi), ``val_objective`` (MSE + NLL: the best epoch is its minimum)
  and ``val_coverage_1sigma`` (fraction of |error| <= sigma over samples and planes);
* **shrinkage of the correction** (:func:`fit_mu_scale`): after training, per depth, the
  least-squares factor ``alpha`` in [0, 1] on the learned correction (validation split):
  the validation MSE of ``baseline + alpha * correction`` is at most that of the baseline
  (``alpha = 0``) and of the raw network (``alpha = 1``) at every depth;
* **sigma calibration** (:func:`fit_sigma_scale`): then, per depth, the factor that makes
  the fraction of validation samples with |error| <= sigma equal to 68.27 % (the
  Gaussian 1-sigma probability) is stored as ``sigma_scale``; the coverage before is
  recorded in ``meta.json`` ``validation``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ppnn.core.errors import PPNNError
from ppnn.nn.epochs import column_stats, make_schedulers, run_epochs, torch_threads
from ppnn.nn.plus import LOG_SIGMA_RANGE, NET_INPUTS, PPNNPlus, PPNNPlusConfig, plus_features
from ppnn.nn.training_config import TrainConfig, TrainResult
from ppnn.nn.training_data import TrainingData, split_tracks

__all__ = ["ONE_SIGMA_COVERAGE", "PlusTrainResult", "plus_samples", "fit_linear_baseline", "fit_mu_scale",
           "fit_sigma_scale", "plus_epoch_functions", "train_plus"]

#: P(|X| <= 1) for a standard normal X, erf(1 / sqrt 2)
ONE_SIGMA_COVERAGE = math.erf(1 / math.sqrt(2))


@dataclass
class PlusTrainResult(TrainResult):
    """:class:`ppnn.nn.training_config.TrainResult` plus the sigma validation figures."""

    extra_validation: dict = field(default_factory=dict)


def plus_samples(data: TrainingData, energy_out_MeV: np.ndarray) -> np.ndarray:
    """Features (S, 6) float32 of every sample of ``data`` (x samples then y samples).

    Sample ``s`` of projection ``b`` and track ``t`` (``s = b n + t``) has the other
    projection's sample ``(1 - b) n + t``; ``energy_out_MeV`` is per track (n,).
    """
    n = data.n_tracks
    if data.n_samples != 2 * n:
        raise PPNNError(f"PPNN+ training needs x and y samples of every track ({2 * n}), got {data.n_samples}")
    e = np.asarray(energy_out_MeV, dtype=np.float32)
    if e.shape != (n,) or not np.all(np.isfinite(e)):
        raise PPNNError(f"PPNN+ training: energy_out_MeV must be {n} finite values (one per track)")
    other = np.r_[np.arange(n, 2 * n), np.arange(n)]
    return plus_features(data.pos_in_mm, data.ang_in_rad, data.pos_out_mm, data.ang_out_rad,
                         data.pos_in_mm[other], data.ang_in_rad[other], data.pos_out_mm[other],
                         data.ang_out_rad[other], np.r_[e, e], length_mm=float(data.z_mm[-1] - data.z_mm[0]))


def fit_linear_baseline(own: np.ndarray, offsets: np.ndarray, depth_mm: np.ndarray,
                        chunk: int = 65_536) -> np.ndarray:
    """``base_op`` (3, O): the straight line along the entry direction plus least squares.

    The entry-angle row is ``depth_mm`` (``z_k - z_in``: small-angle rotation invariance);
    the deviation and deflection rows minimise the squared error of
    ``offsets - theta_in depth ~ c + (dev, defl) @ rows`` (centred, so ``c`` goes to
    ``out_mean``; float64 sums, chunked; a constant input gets a zero row).

    own : (S, 3) raw (dev mm, theta_in rad, defl rad); offsets : (S, O) mm; depth_mm : (O,) mm.
    """
    x = np.asarray(own, dtype=np.float64)
    d = np.asarray(depth_mm, dtype=np.float64)
    xc = x[:, [0, 2]] - x[:, [0, 2]].mean(axis=0)
    xty = np.zeros((2, offsets.shape[1]))
    for s in range(0, len(x), chunk):
        y = offsets[s : s + chunk].astype(np.float64) - np.outer(x[s : s + chunk, 1], d)
        xty += xc[s : s + chunk].T @ y
    rows = np.linalg.lstsq(xc.T @ xc, xty, rcond=None)[0]
    return np.stack([rows[0], d, rows[1]])


def _apply_baseline(own: np.ndarray, offsets: np.ndarray, base_op: np.ndarray, chunk: int = 65_536) -> None:
    """offsets -= own @ base_op, in place, chunked (float32)."""
    b = base_op.astype(np.float32)
    for s in range(0, len(own), chunk):
        offsets[s : s + chunk] -= own[s : s + chunk] @ b


@torch.no_grad()
def _forward_all(net: PPNNPlus, x: torch.Tensor, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    mus, ss = [], []
    for s in range(0, x.shape[0], batch):
        mu, ls = net(x[s : s + batch])
        mus.append(mu)
        ss.append(ls.clamp(*LOG_SIGMA_RANGE))
    return torch.cat(mus), torch.cat(ss)


@torch.no_grad()
def fit_mu_scale(net: PPNNPlus, x_val: torch.Tensor, r_val: torch.Tensor, *, batch: int = 65_536) -> np.ndarray:
    """Per-depth least-squares shrinkage ``alpha = clip(sum mu r / sum mu^2, 0, 1)`` (O,) float64.

    x_val : (S, 5) normalised network inputs; r_val : (S, O) normalised residual targets.
    """
    num = torch.zeros(r_val.shape[1], dtype=torch.float64, device=r_val.device)
    den = torch.zeros(r_val.shape[1], dtype=torch.float64, device=r_val.device)
    for s in range(0, x_val.shape[0], batch):
        mu, _ = net(x_val[s : s + batch])
        num += (mu * r_val[s : s + batch]).sum(0, dtype=torch.float64)
        den += mu.square().sum(0, dtype=torch.float64)
    alpha = torch.where(den > 0, num / den.clamp_min(1e-300), torch.ones_like(den))
    return alpha.clamp(0.0, 1.0).cpu().numpy()


@torch.no_grad()
def fit_sigma_scale(net: PPNNPlus, x_val: torch.Tensor, r_val: torch.Tensor, *, batch: int = 65_536,
                    level: float = ONE_SIGMA_COVERAGE) -> tuple[np.ndarray, np.ndarray]:
    """Per-depth factor on sigma giving coverage ``level`` of |error| <= sigma on validation samples.

    Parameters
    ----------
    net : the trained network (normalised units; its ``mu_scale`` is applied)
    x_val : (S, 5) normalised network inputs; r_val : (S, O) normalised residual targets

    Returns
    -------
    (scale, coverage_before) : (O,) float64 each; ``scale`` is the ``level`` quantile of
    ``|r - mu_scale mu| / exp(s)`` per depth.
    """
    mu, s = _forward_all(net, x_val, batch)
    ratio = ((r_val - mu * net.mu_scale).abs() * torch.exp(-s)).cpu().numpy()  # (S, O)
    before = (ratio <= 1.0).mean(axis=0)
    scale = np.quantile(ratio, level, axis=0)
    return np.maximum(scale, 1e-6), before


def plus_epoch_functions(net: PPNNPlus, opt: torch.optim.Optimizer, plateau: Any, x_tr: torch.Tensor,
                     y_tr: torch.Tensor, x_va: torch.Tensor, y_va: torch.Tensor, out_var: torch.Tensor,
                     eval_batch: int) -> dict[str, Callable]:
    """``start_epoch``, ``train_batch`` and ``end_epoch`` of :func:`ppnn.nn.epochs.run_epochs` for PPNN+.

    The loss of a batch: MSE of the path plus the Gaussian NLL of the log-sigma with the
    mean held fixed; the history row: train MSE (normalised, mm^2) and NLL, the validation
    figures of ``evaluate`` (MSE, NLL, their sum ``val_objective``, 1-sigma coverage),
    lr, time and samples.  ``plateau`` (or None) steps on ``val_objective``.
    """
    device = y_tr.device
    n_out = y_tr.shape[1]
    lo, hi = LOG_SIGMA_RANGE
    acc_sq = torch.zeros(n_out, dtype=torch.float32, device=device)
    acc_nll = torch.zeros((), dtype=torch.float32, device=device)

    def evaluate() -> dict[str, float]:
        sq = torch.zeros(n_out, dtype=torch.float64, device=device)
        nll = torch.zeros((), dtype=torch.float64, device=device)
        cov = torch.zeros((), dtype=torch.float64, device=device)
        net.eval()
        with torch.no_grad():
            for s in range(0, x_va.shape[0], eval_batch):
                mu, ls = net(x_va[s : s + eval_batch])
                ls = ls.clamp(lo, hi)
                err = mu - y_va[s : s + eval_batch]
                e2 = err.square()
                sq += e2.sum(0)
                nll += (0.5 * e2 * torch.exp(-2 * ls) + ls).sum()
                cov += (err.abs() <= torch.exp(ls)).sum()
        denom = x_va.shape[0] * n_out
        mse = float(sq.sum()) / denom
        return {"val_loss": mse, "val_mse_mm2": float((sq * out_var).sum()) / denom,
                "val_nll": float(nll) / denom, "val_objective": mse + float(nll) / denom,
                "val_coverage_1sigma": float(cov) / denom}

    def start_epoch() -> None:
        acc_sq.zero_()
        acc_nll.zero_()

    def train_batch(idx: torch.Tensor) -> torch.Tensor:
        mu, ls = net(x_tr[idx])
        ls = ls.clamp(lo, hi)
        err = mu - y_tr[idx]
        sq = err.square()  # (B, O)
        nll = 0.5 * sq.detach() * torch.exp(-2 * ls) + ls  # mean held fixed: NLL trains sigma only
        acc_sq.add_(sq.detach().sum(0))
        acc_nll.add_(nll.detach().sum())
        return sq.mean() + nll.mean()

    def end_epoch(epoch: int, n_seen: int, t_train: float) -> dict:
        denom = max(n_seen, 1) * n_out
        row = {"epoch": epoch, "train_loss": float(acc_sq.sum()) / denom,
               "train_mse_mm2": float((acc_sq.double() * out_var).sum()) / denom,
               "train_nll": float(acc_nll) / denom}
        row |= evaluate()
        row |= {"lr": opt.param_groups[0]["lr"], "time_s": round(time.perf_counter() - t_train, 3),
                "samples": int(n_seen)}
        if plateau is not None:
            plateau.step(row["val_objective"])
        return row

    return {"start_epoch": start_epoch, "train_batch": train_batch, "end_epoch": end_epoch}


def train_plus(
    data: TrainingData,
    config: TrainConfig,
    *,
    baseline_operator: np.ndarray | None = None,
    on_epoch: Callable[[int, float, float], bool | None] | None = None,
    progress: bool = True,
) -> PlusTrainResult:
    """Train a PPNN+ on ``data`` (which must carry ``energy_out_MeV`` per track).

    Parameters
    ----------
    data : TrainingData with x and y samples and ``energy_out_MeV`` (n_tracks,) MeV
    config : TrainConfig with ``arch="ppnn-plus"``; ``hidden`` are the trunk widths,
        ``baseline`` "linear" or "mlp"
    baseline_operator : (3, P-2) array, required for ``baseline="mlp"``
        (:func:`ppnn.nn.plus.mlp_baseline_operator`), mm per (mm, rad, rad)
    on_epoch, progress : as :func:`ppnn.nn.training.train`

    Returns
    -------
    PlusTrainResult with the best epoch's weights and the fitted ``sigma_scale``.
    """
    t0 = time.perf_counter()
    energy = getattr(data, "energy_out_MeV", None)
    if energy is None:
        raise PPNNError("PPNN+ training needs the exit energies (TrainingData.energy_out_MeV)")
    baseline = getattr(config, "baseline", "mlp")
    n_out = len(data.z_mm) - 2
    if baseline == "mlp":
        if baseline_operator is None:
            raise PPNNError("PPNN+ with baseline 'mlp' needs the MLP baseline operator (3, P-2)")
        base_op = np.asarray(baseline_operator, dtype=np.float64)
        if base_op.shape != (3, n_out):
            raise PPNNError(f"PPNN+ baseline operator: expected shape (3, {n_out}), got {base_op.shape}")
    with torch_threads(config.num_threads) as threads:
        device = torch.device(config.device)
        n_all = data.n_tracks
        n_tracks = n_all if config.max_tracks is None else min(n_all, int(config.max_tracks))
        keep = (np.arange(n_tracks)[None, :] + n_all * np.arange(2)[:, None]).ravel()
        train_idx, val_idx, n_train_t, n_val_t = split_tracks(n_tracks, 2, config.val_fraction, config.seed)
        train_idx, val_idx = keep[train_idx], keep[val_idx]
        feats = plus_samples(data, energy)
        x_tr, y_tr = feats[train_idx], data.offsets_mm[train_idx]  # copies
        x_va, y_va = feats[val_idx], data.offsets_mm[val_idx]
        del feats
        if baseline == "linear":
            base_op = fit_linear_baseline(x_tr[:, :3], y_tr, data.z_mm[1:-1] - data.z_mm[0])
        _apply_baseline(x_tr[:, :3], y_tr, base_op)
        _apply_baseline(x_va[:, :3], y_va, base_op)
        x_tr, x_va = x_tr[:, NET_INPUTS], x_va[:, NET_INPUTS]  # the network never sees theta_in
        in_mean, in_std = column_stats(x_tr)
        out_mean, out_std = column_stats(y_tr)
        for a in (x_tr, x_va):
            a -= in_mean.astype(np.float32)
            a /= in_std.astype(np.float32)
        for a in (y_tr, y_va):
            a -= out_mean.astype(np.float32)
            a /= out_std.astype(np.float32)
        x_tr, y_tr, x_va, y_va = (torch.from_numpy(a).to(device) for a in (x_tr, y_tr, x_va, y_va))
        out_var = torch.from_numpy(out_std**2).to(device)

        gen = torch.Generator().manual_seed(int(config.seed))
        net = PPNNPlus(PPNNPlusConfig(hidden=config.hidden, n_outputs=n_out, baseline=baseline), generator=gen)
        net.set_buffers(in_mean=in_mean.astype(np.float32), in_std=in_std.astype(np.float32),
                        base_op=base_op.astype(np.float32), out_mean=out_mean.astype(np.float32),
                        out_std=out_std.astype(np.float32))
        net.to(device)
        opt = torch.optim.Adam(net.parameters(), lr=config.lr)
        n_tr = x_tr.shape[0]
        sched, plateau = make_schedulers(opt, config, math.ceil(n_tr / config.batch_size))
        prep_s = time.perf_counter() - t0
        epoch_fns = plus_epoch_functions(net, opt, plateau, x_tr, y_tr, x_va, y_va, out_var, config.eval_batch_size)
        run = run_epochs(
            net, config, n_train=n_tr, gen=gen, device=device, opt=opt, sched=sched, **epoch_fns,
            score="val_objective", improved=lambda v, best, best_epoch: best_epoch == 0 or v < best - config.min_delta * max(abs(best), 1.0),
            postfix=lambda r: {"val": f"{r['val_loss']:.4g}", "nll": f"{r['val_nll']:.4g}",
                               "val_mm2": f"{r['val_mse_mm2']:.4g}"},
            desc=f"train ppnn-plus ({config.recipe})", progress=progress, on_epoch=on_epoch)
        if run.best_epoch == 0:
            raise PPNNError("PPNN+ training diverged in the first epoch (val loss not finite): lower the learning rate")
        net.load_state_dict(run.best_state)
        net.eval()
        alpha = fit_mu_scale(net, x_va, y_va, batch=config.eval_batch_size)
        net.set_buffers(mu_scale=alpha.astype(np.float32))
        scale, before = fit_sigma_scale(net, x_va, y_va, batch=config.eval_batch_size)
        net.set_buffers(sigma_scale=scale.astype(np.float32))
        net.to("cpu").eval()
        best_row = run.history[run.best_epoch - 1]
        extra = {
            "objective": best_row["val_objective"],
            "nll_normalised": best_row["val_nll"],
            "coverage_1sigma_uncalibrated": float(before.mean()),
            "coverage_1sigma_uncalibrated_min": float(before.min()),
            "coverage_1sigma_uncalibrated_max": float(before.max()),
            "mu_scale_min": float(alpha.min()),
            "mu_scale_mean": float(alpha.mean()),
            "sigma_scale_min": float(scale.min()),
            "sigma_scale_max": float(scale.max()),
            "sigma_calibration": "per-depth scale: 68.27 % of validation |errors| within sigma",
            "baseline": baseline,
        }
        return PlusTrainResult(
            net=net, history=run.history, best_epoch=run.best_epoch, best_val_loss=best_row["val_loss"],
            best_val_mse_mm2=best_row["val_mse_mm2"], epochs_run=len(run.history), stopped=run.stopped,
            train_time_s=run.train_time_s, prep_time_s=prep_s, n_train_samples=int(n_tr),
            n_val_samples=int(x_va.shape[0]), n_train_tracks=n_train_t, n_val_tracks=n_val_t, num_threads=threads,
            config=config, extra_validation=extra,
        )
