"""The one epoch loop of both trainers, and the pieces they share around it.

:func:`run_epochs` runs the epochs of :func:`ppnn.nn.training.train` (PPNN) and
:func:`ppnn.nn.plus_training.train_plus` (PPNN+): the time limit (an epoch that
would end past it is not started; a running one is cut, checked every 256 steps),
the shuffled batches (one ``torch.randperm`` per epoch from the trainer's
generator), the per-step schedule, the divergence check, the best epoch's weights
and early stopping (:func:`after_epoch`).  What differs between the networks - the
loss of a batch, the validation figures and history row of an epoch, what counts
as an improvement - the trainer passes in.  Also here: :func:`column_stats`
(normalisation statistics), :func:`make_schedulers` and :func:`torch_threads`.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

__all__ = ["EpochsRun", "after_epoch", "column_stats", "make_schedulers", "run_epochs", "torch_threads"]


def after_epoch(epoch: int, train_loss: float, val_loss: float, improved: bool, bad_epochs: int, stopped: str,
                patience: int | None, on_epoch: Callable[[int, float, float], bool | None] | None,
                ) -> tuple[int, str, bool]:
    """End-of-epoch bookkeeping of both trainers: (bad epochs, stop reason, stop now).

    ``on_epoch(epoch, train_loss, val_loss)`` returning False stops ("callback"); a run past
    its time limit (``stopped == "time_limit"``) stops; ``patience`` epochs in a row without
    improvement stop ("early_stopping").
    """
    bad_epochs = 0 if improved else bad_epochs + 1
    if on_epoch is not None and on_epoch(epoch, train_loss, val_loss) is False:
        return bad_epochs, "callback", True
    if stopped == "time_limit":
        return bad_epochs, stopped, True
    if patience is not None and bad_epochs >= patience:
        return bad_epochs, "early_stopping", True
    return bad_epochs, stopped, False


def column_stats(a: np.ndarray, chunk: int = 65_536) -> tuple[np.ndarray, np.ndarray]:
    """Column mean and std (C,) float64 of ``a`` (S, C) (float64 accumulation, in chunks); zero std -> 1."""
    s1 = np.zeros(a.shape[1])
    s2 = np.zeros(a.shape[1])
    for i in range(0, len(a), chunk):
        c = a[i : i + chunk].astype(np.float64)
        s1 += c.sum(0)
        s2 += np.square(c).sum(0)
    mean = s1 / len(a)
    std = np.sqrt(np.maximum(s2 / len(a) - mean**2, 0.0))
    std[~(std > 1e-12 * np.maximum(1.0, np.abs(mean)))] = 1.0
    return mean, std


def make_schedulers(opt: torch.optim.Optimizer, config: Any, steps: int) -> tuple[Any, Any]:
    """``(per-step scheduler or None, ReduceLROnPlateau or None)`` for ``config.schedule``.

    ``"onecycle"`` (30 % warm-up to ``config.lr``) and ``"cosine"`` (to 0) step once per
    batch over ``config.epochs * steps`` steps; ``"plateau"`` multiplies the lr by 0.3
    after 3 epochs without improvement (stepped by the trainer); ``"constant"``: neither.
    """
    sched = None
    if config.schedule == "onecycle":
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=config.epochs * steps,
                                                    pct_start=0.3)
    elif config.schedule == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs * steps)
    plateau = (torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.3, patience=3)
               if config.schedule == "plateau" else None)
    return sched, plateau


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[int]:
    """Run with ``n`` torch CPU threads (None: leave as is); yields the count in use, restores it after."""
    old = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(int(n))
    try:
        yield torch.get_num_threads()
    finally:
        torch.set_num_threads(old)


@dataclass
class EpochsRun:
    """Outcome of :func:`run_epochs`.

    Attributes
    ----------
    history : one row per epoch run (the trainer's ``end_epoch`` rows)
    best_epoch : 1-based epoch of the best validation score; 0 when none was finite
    best_state : the network's state dict at ``best_epoch`` (clones)
    stopped : "epochs", "time_limit", "diverged", "callback" or "early_stopping"
    train_time_s : wall time of the loop, s
    """

    history: list[dict]
    best_epoch: int
    best_state: dict
    stopped: str
    train_time_s: float


def run_epochs(
    net: torch.nn.Module,
    config: Any,
    *,
    n_train: int,
    gen: torch.Generator,
    device: torch.device,
    opt: torch.optim.Optimizer,
    sched: Any,
    start_epoch: Callable[[], None],
    train_batch: Callable[[torch.Tensor], torch.Tensor],
    end_epoch: Callable[[int, int, float], dict],
    score: str,
    improved: Callable[[float, float, int], bool],
    postfix: Callable[[dict], dict],
    desc: str,
    progress: bool = True,
    on_epoch: Callable[[int, float, float], bool | None] | None = None,
) -> EpochsRun:
    """Run up to ``config.epochs`` epochs over ``n_train`` training samples.

    Per epoch: ``start_epoch()``; per batch of sample indices ``idx``, ``loss =
    train_batch(idx)`` (forward, accumulating the trainer's sums), then the backward pass,
    the optimiser step and ``sched.step()``; then ``row = end_epoch(epoch, n_seen,
    t_train)`` (validation figures, ``"train_loss"``, ``"val_loss"`` and whatever else the
    history holds; a plateau schedule is stepped there).  ``row[score]`` not finite stops
    ("diverged"); ``improved(row[score], best score, best epoch)`` decides a new best.
    ``config`` supplies ``epochs``, ``batch_size``, ``time_limit_s`` and ``patience``.
    """
    history: list[dict] = []
    best_score, best_epoch = math.inf, 0
    best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    stopped, bad_epochs = "epochs", 0
    t_train = time.perf_counter()
    bar = tqdm(range(1, config.epochs + 1), desc=desc, unit="epoch", disable=not progress, leave=False)
    for epoch in bar:
        elapsed = time.perf_counter() - t_train
        if config.time_limit_s is not None and epoch > 1 and elapsed + elapsed / (epoch - 1) > config.time_limit_s:
            stopped = "time_limit"
            break
        net.train()
        start_epoch()
        perm = torch.randperm(n_train, generator=gen).to(device)
        n_seen = n_train
        for step, s in enumerate(range(0, n_train, config.batch_size)):
            if (config.time_limit_s is not None and step and step % 256 == 0
                    and time.perf_counter() - t_train > config.time_limit_s):
                n_seen, stopped = s, "time_limit"  # a partial epoch (long epochs of small batches)
                break
            loss = train_batch(perm[s : s + config.batch_size])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
        row = end_epoch(epoch, n_seen, t_train)
        history.append(row)
        bar.set_postfix(**postfix(row))
        if not math.isfinite(row[score]):
            stopped = "diverged"
            break
        better = improved(row[score], best_score, best_epoch)
        if better:
            best_score, best_epoch = row[score], epoch
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        bad_epochs, stopped, stop = after_epoch(epoch, row["train_loss"], row["val_loss"], better, bad_epochs,
                                                stopped, config.patience, on_epoch)
        if stop:
            break
    bar.close()
    return EpochsRun(history=history, best_epoch=best_epoch, best_state=best_state, stopped=stopped,
                     train_time_s=time.perf_counter() - t_train)
