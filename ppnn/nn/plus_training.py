"""Training of PPNN+ (:mod:`ppnn.nn.plus`): data, baseline, the loop, sigma calibration.

Called by :func:`ppnn.nn.training.train` for ``TrainConfig(arch="ppnn-plus")``; the
split by track, the recipes, the schedules, early stopping and the time limit are
those of :mod:`ppnn.nn.training` (same ``TrainConfig``).  What differs:

* **samples**: every track gives two, own = x (other = y) and own = y (other = x);
  the inputs are :func:`ppnn.nn.plus.plus_features` (both projections and the exit
  energy, which :class:`ppnn.nn.training.TrainingData` carries per track);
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

import numpy as np
import torch
from tqdm import tqdm

from ppnn.core.errors import PPNNError
from ppnn.nn.plus import LOG_SIGMA_RANGE, NET_INPUTS, PPNNPlus, PPNNPlusConfig, plus_features
from ppnn.nn.training import TrainConfig, TrainingData, TrainResult, _after_epoch, _stats, split_tracks

__all__ = ["ONE_SIGMA_COVERAGE", "PlusTrainResult", "plus_samples", "fit_linear_baseline", "fit_mu_scale",
           "fit_sigma_scale", "train_plus"]

#: P(|X| <= 1) for a standard normal X, erf(1 / sqrt 2)
ONE_SIGMA_COVERAGE = math.erf(1 / math.sqrt(2))


@dataclass
class PlusTrainResult(TrainResult):
    """:class:`ppnn.nn.training.TrainResult` plus the sigma validation figures."""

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
    old_threads = torch.get_num_threads()
    if config.num_threads is not None:
        torch.set_num_threads(int(config.num_threads))
    threads = torch.get_num_threads()
    try:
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
        in_mean, in_std = _stats(x_tr)
        out_mean, out_std = _stats(y_tr)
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
        steps = math.ceil(n_tr / config.batch_size)
        sched = None
        if config.schedule == "onecycle":
            sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=config.epochs * steps,
                                                        pct_start=0.3)
        elif config.schedule == "cosine":
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs * steps)
        plateau = (torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.3, patience=3)
                   if config.schedule == "plateau" else None)
        lo, hi = LOG_SIGMA_RANGE
        prep_s = time.perf_counter() - t0

        def evaluate() -> dict[str, float]:
            sq = torch.zeros(n_out, dtype=torch.float64, device=device)
            nll = torch.zeros((), dtype=torch.float64, device=device)
            cov = torch.zeros((), dtype=torch.float64, device=device)
            net.eval()
            with torch.no_grad():
                for s in range(0, x_va.shape[0], config.eval_batch_size):
                    mu, ls = net(x_va[s : s + config.eval_batch_size])
                    ls = ls.clamp(lo, hi)
                    err = mu - y_va[s : s + config.eval_batch_size]
                    e2 = err.square()
                    sq += e2.sum(0)
                    nll += (0.5 * e2 * torch.exp(-2 * ls) + ls).sum()
                    cov += (err.abs() <= torch.exp(ls)).sum()
            denom = x_va.shape[0] * n_out
            mse = float(sq.sum()) / denom
            return {"val_loss": mse, "val_mse_mm2": float((sq * out_var).sum()) / denom,
                    "val_nll": float(nll) / denom, "val_objective": mse + float(nll) / denom,
                    "val_coverage_1sigma": float(cov) / denom}

        history: list[dict] = []
        best = (math.inf, math.inf, 0, math.inf)  # objective, mse_mm2, epoch, val_loss
        best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        stopped, bad_epochs = "epochs", 0
        t_train = time.perf_counter()
        bar = tqdm(range(1, config.epochs + 1), desc=f"train ppnn-plus ({config.recipe})", unit="epoch",
                   disable=not progress, leave=False)
        for epoch in bar:
            elapsed = time.perf_counter() - t_train
            if config.time_limit_s is not None and epoch > 1 and elapsed + elapsed / (epoch - 1) > config.time_limit_s:
                stopped = "time_limit"
                break
            net.train()
            acc_sq = torch.zeros(n_out, dtype=torch.float32, device=device)
            acc_nll = torch.zeros((), dtype=torch.float32, device=device)
            perm = torch.randperm(n_tr, generator=gen).to(device)
            n_seen = n_tr
            for step, s in enumerate(range(0, n_tr, config.batch_size)):
                if (config.time_limit_s is not None and step and step % 256 == 0
                        and time.perf_counter() - t_train > config.time_limit_s):
                    n_seen, stopped = s, "time_limit"
                    break
                idx = perm[s : s + config.batch_size]
                mu, ls = net(x_tr[idx])
                ls = ls.clamp(lo, hi)
                err = mu - y_tr[idx]
                sq = err.square()  # (B, O)
                nll = 0.5 * sq.detach() * torch.exp(-2 * ls) + ls  # mean held fixed: NLL trains sigma only
                loss = sq.mean() + nll.mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                if sched is not None:
                    sched.step()
                acc_sq += sq.detach().sum(0)
                acc_nll += nll.detach().sum()
            denom = max(n_seen, 1) * n_out
            train_loss = float(acc_sq.sum()) / denom
            row = {"epoch": epoch, "train_loss": train_loss,
                   "train_mse_mm2": float((acc_sq.double() * out_var).sum()) / denom,
                   "train_nll": float(acc_nll) / denom}
            row |= evaluate()
            row |= {"lr": opt.param_groups[0]["lr"], "time_s": round(time.perf_counter() - t_train, 3),
                    "samples": int(n_seen)}
            history.append(row)
            if plateau is not None:
                plateau.step(row["val_objective"])
            bar.set_postfix(val=f"{row['val_loss']:.4g}", nll=f"{row['val_nll']:.4g}",
                            val_mm2=f"{row['val_mse_mm2']:.4g}")
            if not math.isfinite(row["val_objective"]):
                stopped = "diverged"
                break
            # the objective can be negative (NLL): compare improvements on an absolute scale
            improved = best[2] == 0 or row["val_objective"] < best[0] - config.min_delta * max(abs(best[0]), 1.0)
            if improved:
                best = (row["val_objective"], row["val_mse_mm2"], epoch, row["val_loss"])
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            bad_epochs, stopped, stop = _after_epoch(epoch, train_loss, row["val_loss"], improved, bad_epochs, stopped,
                                                     config.patience, on_epoch)
            if stop:
                break
        bar.close()
        train_s = time.perf_counter() - t_train
        if best[2] == 0:
            raise PPNNError("PPNN+ training diverged in the first epoch (val loss not finite): lower the learning rate")
        net.load_state_dict(best_state)
        net.eval()
        alpha = fit_mu_scale(net, x_va, y_va, batch=config.eval_batch_size)
        net.set_buffers(mu_scale=alpha.astype(np.float32))
        scale, before = fit_sigma_scale(net, x_va, y_va, batch=config.eval_batch_size)
        net.set_buffers(sigma_scale=scale.astype(np.float32))
        net.to("cpu").eval()
        best_row = history[best[2] - 1]
        extra = {
            "objective": best[0],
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
            net=net, history=history, best_epoch=best[2], best_val_loss=best[3], best_val_mse_mm2=best[1],
            epochs_run=len(history), stopped=stopped, train_time_s=train_s, prep_time_s=prep_s,
            n_train_samples=int(n_tr), n_val_samples=int(x_va.shape[0]), n_train_tracks=n_train_t,
            n_val_tracks=n_val_t, num_threads=threads, config=config, extra_validation=extra,
        )
    finally:
        torch.set_num_threads(old_threads)
