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

Recipes (:data:`RECIPES`):

* ``paper``: the study's settings, Adam at a fixed lr 1e-5, batch 32, 1000 epochs,
  no early stopping (meant for a GPU; about 80 s/epoch on a K80 in the study).
* ``fast``: the default for a 2-core CPU: batch 2048, Adam with a one-cycle
  schedule (peak lr 3e-3), 40 epochs, one torch thread; data held as contiguous
  float32 tensors, shuffled by an index permutation per epoch.

Early stopping (``patience``) and a time limit are available for every recipe;
the best validation epoch's weights are always restored.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ppnn.core.errors import PPNNError, TrackSetError
from ppnn.io.trackset import open_trackset, require_interior_truth
from ppnn.nn.modelio import META_FILE, save_model
from ppnn.nn.network import PPNN, PPNNConfig, feature_matrix

__all__ = [
    "RECIPES",
    "SCHEDULES",
    "ARCHS",
    "PLUS_BASELINES",
    "PLUS_HIDDEN",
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

#: recipe presets; every value can be overridden in TrainConfig.from_recipe
RECIPES: dict[str, dict[str, Any]] = {
    # one-cycle is its own stopping rule (its last, low-lr epochs give the best loss), so no
    # early stopping by default; one thread: on a 2-core machine with other busy processes two
    # torch threads were 6-15x slower per step than one (measured, docs/ppnn.md)
    "fast": dict(epochs=40, batch_size=2048, lr=3e-3, schedule="onecycle", patience=None, num_threads=1),
    # the study: Adam, lr 1e-5, batch 32, 1000 epochs, no early stopping mentioned
    "paper": dict(epochs=1000, batch_size=32, lr=1e-5, schedule="constant", patience=None, num_threads=None),
}
SCHEDULES: tuple[str, ...] = ("constant", "onecycle", "cosine", "plateau")
#: network families: the study's PPNN (ppnn.nn.network) and PPNN+ (ppnn.nn.plus)
ARCHS: tuple[str, ...] = ("ppnn", "ppnn-plus")
#: the fixed linear part of a PPNN+ (ppnn.nn.plus.BASELINES)
PLUS_BASELINES: tuple[str, ...] = ("linear", "mlp")
#: PPNN+ trunk widths used by from_recipe(arch="ppnn-plus") unless ``hidden`` is given
PLUS_HIDDEN: tuple[int, ...] = (64, 128, 128)


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (validated on construction; errors name the field).

    Parameters
    ----------
    recipe : str
        Name of the preset the settings came from ("fast", "paper" or "custom").
    epochs : int
        Maximum number of passes over the training split.
    batch_size : int
        Samples per optimiser step.
    lr : float
        Adam learning rate (the peak lr of the one-cycle and cosine schedules).
    schedule : str
        "constant", "onecycle" (per step, 30 % warm-up), "cosine" (per step, to 0)
        or "plateau" (lr x 0.3 after 3 epochs without improvement of val_loss).
    patience : int or None
        Stop after this many epochs without a new best val_loss; None: never.
    min_delta : float
        Relative improvement of val_loss that counts as new best.
    time_limit_s : float or None
        Do not start an epoch that would end after this many seconds of training; an
        epoch running past it is cut (checked every 256 steps; its ``samples`` < the split).
    val_fraction : float
        Fraction of tracks held out for validation (the study: 0.2).
    seed : int
        Seeds the split, the initial weights and the shuffling.
    max_tracks : int or None
        Use only the first ``max_tracks`` tracks of the data.
    features : tuple of str
        Network inputs (the study's: dx, dtheta).
    hidden : tuple of int
        Hidden layer widths (the study's: 24, 48, 96).
    linear_baseline : bool
        Add a least-squares linear map of the inputs to the de-normalised output
        (see :class:`ppnn.nn.network.PPNNConfig`); False is the study's form.
    num_threads : int or None
        torch CPU threads during training (None: torch's default); restored afterwards.
        The fast recipe uses 1 (robust on a shared 2-core machine).
    device : str
        torch device ("cpu"; "cuda" if available, for the paper recipe).
    eval_batch_size : int
        Samples per forward pass when evaluating the validation loss.
    arch : str
        "ppnn" (the study's network, :mod:`ppnn.nn.network`) or "ppnn-plus"
        (:mod:`ppnn.nn.plus`, trained by :mod:`ppnn.nn.plus_training`; ``hidden`` are
        its trunk widths, ``features`` and ``linear_baseline`` are not used).
    baseline : str
        PPNN+ only: its fixed linear part, "mlp" (the MLP operator, passed as
        ``baseline_operator`` to :func:`train`) or "linear" (least squares).
    """

    recipe: str = "fast"
    epochs: int = 40
    batch_size: int = 2048
    lr: float = 3e-3
    schedule: str = "onecycle"
    patience: int | None = None
    min_delta: float = 1e-4
    time_limit_s: float | None = None
    val_fraction: float = 0.2
    seed: int = 0
    max_tracks: int | None = None
    features: tuple[str, ...] = ("dx", "dtheta")
    hidden: tuple[int, ...] = (24, 48, 96)
    linear_baseline: bool = False
    num_threads: int | None = 1
    device: str = "cpu"
    eval_batch_size: int = 65_536
    arch: str = "ppnn"
    baseline: str = "mlp"

    def __post_init__(self) -> None:
        object.__setattr__(self, "features", tuple(self.features))
        object.__setattr__(self, "hidden", tuple(self.hidden))

        def bad(name: str, why: str) -> PPNNError:
            return PPNNError(f"TrainConfig.{name}: {why}, got {getattr(self, name)!r}")

        if self.recipe not in (*RECIPES, "custom"):
            raise bad("recipe", f"must be one of {[*RECIPES, 'custom']}")
        if int(self.epochs) < 1:
            raise bad("epochs", "must be >= 1")
        if int(self.batch_size) < 1:
            raise bad("batch_size", "must be >= 1")
        if not (float(self.lr) > 0 and math.isfinite(self.lr)):
            raise bad("lr", "must be a finite number > 0")
        if self.schedule not in SCHEDULES:
            raise bad("schedule", f"must be one of {list(SCHEDULES)}")
        if self.patience is not None and int(self.patience) < 1:
            raise bad("patience", "must be >= 1 or None")
        if not (0 <= self.min_delta < 1):
            raise bad("min_delta", "must be in [0, 1)")
        if self.time_limit_s is not None and not float(self.time_limit_s) > 0:
            raise bad("time_limit_s", "must be > 0 or None")
        if not (0 < self.val_fraction < 1):
            raise bad("val_fraction", "must be in (0, 1)")
        if self.max_tracks is not None and int(self.max_tracks) < 2:
            raise bad("max_tracks", "must be >= 2 or None")
        if self.num_threads is not None and int(self.num_threads) < 1:
            raise bad("num_threads", "must be >= 1 or None")
        if int(self.eval_batch_size) < 1:
            raise bad("eval_batch_size", "must be >= 1")
        if self.arch not in ARCHS:
            raise bad("arch", f"must be one of {list(ARCHS)}")
        if self.baseline not in PLUS_BASELINES:
            raise bad("baseline", f"must be one of {list(PLUS_BASELINES)}")

    @classmethod
    def from_recipe(cls, recipe: str = "fast", **overrides: Any) -> TrainConfig:
        """Preset ``recipe`` with ``overrides`` applied as given (``patience=None`` turns
        early stopping off; leave a key out to keep the recipe's value)."""
        if recipe not in RECIPES:
            raise PPNNError(f"TrainConfig.recipe: unknown recipe {recipe!r}; expected one of {list(RECIPES)}")
        values = dict(RECIPES[recipe])
        if overrides.get("arch") == "ppnn-plus":
            values["hidden"] = PLUS_HIDDEN
        values.update(overrides)
        return cls(recipe=recipe, **values)

    def to_json_dict(self) -> dict:
        """JSON-able settings (stored in meta.json under training.config)."""
        d = asdict(self)
        d["features"] = list(self.features)
        d["hidden"] = list(self.hidden)
        return d


@dataclass(frozen=True)
class TrainingData:
    """Training samples: one per track and projection (x samples then y samples).

    Attributes
    ----------
    z_mm : (P,) float64 plane depths, mm
    pos_in_mm, ang_in_rad, pos_out_mm, ang_out_rad : (S,) float32 entry/exit position
        (mm) and projected angle (rad) of each sample
    offsets_mm : (S, P-2) float32 target x(z_k) - x_in at the interior planes, mm
    n_tracks : int
        Tracks; S = n_projections * n_tracks and sample s belongs to track s % n_tracks.
    energy_MeV, phantom, physics : provenance of the tracks
    provenance : dict
        JSON-able: file, seed, source, protons_simulated, ...
    energy_out_MeV : (n_tracks,) float32 or None
        Exit energy per track, MeV (an input of PPNN+; None when not read).
    """

    z_mm: np.ndarray
    pos_in_mm: np.ndarray
    ang_in_rad: np.ndarray
    pos_out_mm: np.ndarray
    ang_out_rad: np.ndarray
    offsets_mm: np.ndarray
    n_tracks: int
    energy_MeV: float
    phantom: dict | None = None
    physics: str = "unknown"
    provenance: dict = field(default_factory=dict)
    energy_out_MeV: np.ndarray | None = None

    def __post_init__(self) -> None:
        s = self.offsets_mm.shape[0]
        if self.offsets_mm.ndim != 2 or self.offsets_mm.shape[1] != len(self.z_mm) - 2:
            raise PPNNError(
                f"TrainingData.offsets_mm: expected shape (S, {len(self.z_mm) - 2}), got {self.offsets_mm.shape}"
            )
        for name in ("pos_in_mm", "ang_in_rad", "pos_out_mm", "ang_out_rad"):
            if getattr(self, name).shape != (s,):
                raise PPNNError(f"TrainingData.{name}: expected shape ({s},), got {getattr(self, name).shape}")
        if self.n_tracks < 1 or s % self.n_tracks:
            raise PPNNError(f"TrainingData.n_tracks: {self.n_tracks} does not divide the {s} samples")
        if self.energy_out_MeV is not None and np.shape(self.energy_out_MeV) != (self.n_tracks,):
            raise PPNNError(f"TrainingData.energy_out_MeV: expected shape ({self.n_tracks},), "
                            f"got {np.shape(self.energy_out_MeV)}")

    @property
    def n_samples(self) -> int:
        """S, the number of samples."""
        return int(self.offsets_mm.shape[0])


def training_data_from_arrays(
    z_mm: np.ndarray,
    x_mm: np.ndarray,
    theta_in_rad: np.ndarray,
    theta_out_rad: np.ndarray,
    y_mm: np.ndarray | None = None,
    phi_in_rad: np.ndarray | None = None,
    phi_out_rad: np.ndarray | None = None,
    *,
    energy_MeV: float,
    phantom: dict | None = None,
    physics: str = "unknown",
    provenance: dict | None = None,
    energy_out_MeV: np.ndarray | None = None,
) -> TrainingData:
    """Samples from track arrays: x (N, P) with theta (N,), and optionally y with phi
    (and the exit energies (N,) MeV, for PPNN+)."""
    z = np.asarray(z_mm, dtype=np.float64)
    blocks = [(x_mm, theta_in_rad, theta_out_rad)]
    if y_mm is not None:
        if phi_in_rad is None or phi_out_rad is None:
            raise PPNNError("training_data_from_arrays: y_mm needs phi_in_rad and phi_out_rad")
        blocks.append((y_mm, phi_in_rad, phi_out_rad))
    n = np.asarray(x_mm).shape[0]
    p = len(z)
    for pos, a_in, a_out in blocks:
        if np.shape(pos) != (n, p):
            raise PPNNError(f"training_data_from_arrays: positions must have shape ({n}, {p}), got {np.shape(pos)}")
        if np.shape(a_in) != (n,) or np.shape(a_out) != (n,):
            raise PPNNError(f"training_data_from_arrays: angles must have shape ({n},)")
    s = n * len(blocks)
    offsets = np.empty((s, p - 2), dtype=np.float32)
    pin, ain, pout, aout = (np.empty(s, dtype=np.float32) for _ in range(4))
    for b, (pos, a_in, a_out) in enumerate(blocks):
        pos = np.asarray(pos)
        sl = slice(b * n, (b + 1) * n)
        np.subtract(pos[:, 1:-1], pos[:, :1], out=offsets[sl], casting="same_kind")
        pin[sl], pout[sl], ain[sl], aout[sl] = pos[:, 0], pos[:, -1], a_in, a_out
    for name, a in (("positions", offsets), ("angles", ain), ("angles", aout)):
        if not np.all(np.isfinite(a)):
            raise PPNNError(f"training_data_from_arrays: {name} contain NaN or inf")
    return TrainingData(
        z_mm=z, pos_in_mm=pin, ang_in_rad=ain, pos_out_mm=pout, ang_out_rad=aout, offsets_mm=offsets,
        n_tracks=n, energy_MeV=float(energy_MeV), phantom=phantom, physics=str(physics),
        provenance=dict(provenance or {}),
        energy_out_MeV=None if energy_out_MeV is None else np.asarray(energy_out_MeV, dtype=np.float32),
    )


def _meta_provenance(meta: Any) -> dict:
    return {
        "seed": getattr(meta, "seed", None),
        "protons_simulated": getattr(meta, "protons_simulated", None),
        "source": getattr(meta, "source", None),
        "software_version": getattr(meta, "software_version", None),
    }


def training_data_from_trackset(ts: Any, *, file: str | None = None) -> TrainingData:
    """Samples (x and y) from a :class:`ppnn.io.trackset.TrackSet`."""
    return training_data_from_arrays(
        ts.z_mm, ts.x_mm, ts.theta_in_rad, ts.theta_out_rad, ts.y_mm, ts.phi_in_rad, ts.phi_out_rad,
        energy_MeV=ts.meta.energy_MeV, phantom=ts.meta.phantom, physics=ts.meta.physics,
        provenance={"file": file, "n_tracks": int(ts.x_mm.shape[0]), **_meta_provenance(ts.meta)},
        energy_out_MeV=getattr(ts, "energy_out_MeV", None),
    )


def load_training_data(
    path: str | os.PathLike, *, max_tracks: int | None = None, chunk_size: int = 100_000
) -> TrainingData:
    """Samples from a track-set HDF5 file, read in chunks (memory O(samples) + O(chunk)).

    The first ``max_tracks`` tracks are used (all by default).
    """
    path = Path(path)
    if not path.exists():
        raise TrackSetError(f"track-set file {path} does not exist")
    fields = ["x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad", "energy_out_MeV"]
    with open_trackset(path) as reader:
        require_interior_truth(reader, "training (the true path is the target)")  # a two-plane scan: one line
        z = np.asarray(reader.z_mm, dtype=np.float64)
        n_all = int(reader.n_tracks)
        n = n_all if max_tracks is None else min(n_all, int(max_tracks))
        if n < 2:
            raise TrackSetError(f"{path}: {n} track(s); at least 2 are needed to train")
        p = len(z)
        offsets = np.empty((2 * n, p - 2), dtype=np.float32)
        pin, ain, pout, aout = (np.empty(2 * n, dtype=np.float32) for _ in range(4))
        e_out = np.empty(n, dtype=np.float32)
        start = 0
        for chunk in reader.iter_chunks(chunk_size=chunk_size, fields=fields):
            if start >= n:
                break
            m = min(len(chunk["x_mm"]), n - start)
            e_out[start : start + m] = chunk["energy_out_MeV"][:m]
            for b, (pk, ik, ok) in enumerate(
                (("x_mm", "theta_in_rad", "theta_out_rad"), ("y_mm", "phi_in_rad", "phi_out_rad"))
            ):
                pos = np.asarray(chunk[pk][:m])
                sl = slice(b * n + start, b * n + start + m)
                np.subtract(pos[:, 1:-1], pos[:, :1], out=offsets[sl], casting="same_kind")
                pin[sl], pout[sl] = pos[:, 0], pos[:, -1]
                ain[sl], aout[sl] = chunk[ik][:m], chunk[ok][:m]
            start += m
        if start != n:
            raise TrackSetError(f"{path}: expected {n} tracks from the reader, got {start}")
        meta = reader.meta
    prov = {"file": str(path), "n_tracks": n, "n_tracks_in_file": n_all, **_meta_provenance(meta)}
    return TrainingData(
        z_mm=z, pos_in_mm=pin, ang_in_rad=ain, pos_out_mm=pout, ang_out_rad=aout, offsets_mm=offsets,
        n_tracks=n, energy_MeV=float(meta.energy_MeV), phantom=meta.phantom, physics=str(meta.physics),
        provenance=prov, energy_out_MeV=e_out,
    )


@dataclass
class TrainResult:
    """Outcome of :func:`train` (``net`` holds the best weights, in eval mode)."""

    net: Any
    history: list[dict]
    best_epoch: int
    best_val_loss: float
    best_val_mse_mm2: float
    epochs_run: int
    stopped: str
    train_time_s: float
    prep_time_s: float
    n_train_samples: int
    n_val_samples: int
    n_train_tracks: int
    n_val_tracks: int
    num_threads: int
    config: TrainConfig

    @property
    def epoch_time_s(self) -> float:
        """Mean wall time of one epoch (training pass + validation), s."""
        return self.train_time_s / max(self.epochs_run, 1)

    def summary(self) -> dict:
        """JSON-able summary (stored in meta.json under training / validation)."""
        return {
            "recipe": self.config.recipe,
            "config": self.config.to_json_dict(),
            "epochs_run": self.epochs_run,
            "best_epoch": self.best_epoch,
            "stopped": self.stopped,
            "train_time_s": round(self.train_time_s, 3),
            "prep_time_s": round(self.prep_time_s, 3),
            "epoch_time_s": round(self.epoch_time_s, 3),
            "n_train_samples": self.n_train_samples,
            "n_val_samples": self.n_val_samples,
            "n_train_tracks": self.n_train_tracks,
            "n_val_tracks": self.n_val_tracks,
            "num_threads": self.num_threads,
            "device": self.config.device,
        }


def split_tracks(n_tracks: int, n_proj: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Sample indices (train, val) and track counts of the seeded split by track.

    Tracks ``0..n_tracks-1`` are permuted with ``numpy.random.default_rng(seed)``; the
    first ``round(val_fraction * n_tracks)`` are validation tracks.  Sample ``s`` of
    projection ``b`` of track ``t`` is ``b * n_tracks + t``.
    """
    perm = np.random.default_rng(seed).permutation(n_tracks)
    n_val = max(1, min(n_tracks - 1, int(round(val_fraction * n_tracks))))
    val_t, train_t = np.sort(perm[:n_val]), np.sort(perm[n_val:])
    block = n_tracks * np.arange(n_proj)[:, None]
    return (train_t[None, :] + block).ravel(), (val_t[None, :] + block).ravel(), len(train_t), n_val


def _after_epoch(epoch: int, train_loss: float, val_loss: float, improved: bool, bad_epochs: int, stopped: str,
                 patience: int | None, on_epoch: Callable[[int, float, float], bool | None] | None,
                 ) -> tuple[int, str, bool]:
    """End-of-epoch bookkeeping shared by the PPNN and PPNN+ trainings: (bad epochs, stop reason, stop now).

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


def _stats(a: np.ndarray, chunk: int = 65_536) -> tuple[np.ndarray, np.ndarray]:
    """Column mean and std (float64 accumulation, in chunks); zero std -> 1."""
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
        # imported here: ppnn.nn.plus_training imports this module (TrainConfig, TrainingData)
        from ppnn.nn.plus_training import train_plus

        return train_plus(data, config, baseline_operator=baseline_operator, on_epoch=on_epoch, progress=progress)

    t0 = time.perf_counter()
    old_threads = torch.get_num_threads()
    if config.num_threads is not None:
        torch.set_num_threads(int(config.num_threads))
    threads = torch.get_num_threads()
    try:
        device = torch.device(config.device)
        n_tracks = data.n_tracks if config.max_tracks is None else min(data.n_tracks, int(config.max_tracks))
        n_proj = data.n_samples // data.n_tracks
        keep = (np.arange(n_tracks)[None, :] + data.n_tracks * np.arange(n_proj)[:, None]).ravel()
        train_idx, val_idx, n_train_t, n_val_t = split_tracks(n_tracks, n_proj, config.val_fraction, config.seed)
        train_idx, val_idx = keep[train_idx], keep[val_idx]

        feats = feature_matrix(config.features, data.pos_in_mm, data.ang_in_rad, data.pos_out_mm, data.ang_out_rad)
        x_tr, y_tr = feats[train_idx], data.offsets_mm[train_idx]  # (S_tr, F), (S_tr, O) copies
        x_va, y_va = feats[val_idx], data.offsets_mm[val_idx]
        in_mean, in_std = _stats(x_tr)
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
        out_mean, out_std = _stats(y_tr)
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
        n_tr, n_out = x_tr.shape[0], y_tr.shape[1]
        steps = math.ceil(n_tr / config.batch_size)
        sched = None
        if config.schedule == "onecycle":
            sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=config.epochs * steps, pct_start=0.3)
        elif config.schedule == "cosine":
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs * steps)
        plateau = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.3, patience=3) if config.schedule == "plateau" else None
        prep_s = time.perf_counter() - t0

        def evaluate() -> tuple[float, float]:
            acc = torch.zeros(n_out, dtype=torch.float64, device=device)
            net.eval()
            with torch.no_grad():
                for s in range(0, x_va.shape[0], config.eval_batch_size):
                    acc += (net(x_va[s : s + config.eval_batch_size]) - y_va[s : s + config.eval_batch_size]).square().sum(0)
            denom = x_va.shape[0] * n_out
            return float(acc.sum()) / denom, float((acc * out_var).sum()) / denom

        history: list[dict] = []
        best = (math.inf, math.inf, 0)
        best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        stopped, bad_epochs = "epochs", 0
        t_train = time.perf_counter()
        bar = tqdm(range(1, config.epochs + 1), desc=f"train ppnn ({config.recipe})", unit="epoch", disable=not progress, leave=False)
        for epoch in bar:
            elapsed = time.perf_counter() - t_train
            if config.time_limit_s is not None and epoch > 1 and elapsed + elapsed / (epoch - 1) > config.time_limit_s:
                stopped = "time_limit"
                break
            net.train()
            acc = torch.zeros(n_out, dtype=torch.float32, device=device)
            perm = torch.randperm(n_tr, generator=gen).to(device)
            n_seen = n_tr
            for step, s in enumerate(range(0, n_tr, config.batch_size)):
                if (config.time_limit_s is not None and step and step % 256 == 0
                        and time.perf_counter() - t_train > config.time_limit_s):
                    n_seen, stopped = s, "time_limit"  # a partial epoch (long epochs of small batches)
                    break
                idx = perm[s : s + config.batch_size]
                sq = (net(x_tr[idx]) - y_tr[idx]).square()  # (B, O)
                loss = sq.mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                if sched is not None:
                    sched.step()
                acc += sq.detach().sum(0)
            train_loss = float(acc.sum()) / (n_seen * n_out)
            train_mm2 = float((acc.double() * out_var).sum()) / (n_seen * n_out)
            val_loss, val_mm2 = evaluate()
            if plateau is not None:
                plateau.step(val_loss)
            history.append(
                {
                    "epoch": epoch,
                    "train_loss": train_loss,
                    "val_loss": val_loss,
                    "train_mse_mm2": train_mm2,
                    "val_mse_mm2": val_mm2,
                    "lr": opt.param_groups[0]["lr"],
                    "time_s": round(time.perf_counter() - t_train, 3),
                    "samples": int(n_seen),
                }
            )
            bar.set_postfix(train=f"{train_loss:.4g}", val=f"{val_loss:.4g}", val_mm2=f"{val_mm2:.4g}")
            if not math.isfinite(val_loss):
                stopped = "diverged"
                break
            improved = val_loss < best[0] * (1 - config.min_delta)
            if improved:
                best = (val_loss, val_mm2, epoch)
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            bad_epochs, stopped, stop = _after_epoch(epoch, train_loss, val_loss, improved, bad_epochs, stopped,
                                                     config.patience, on_epoch)
            if stop:
                break
        bar.close()
        train_s = time.perf_counter() - t_train
        if best[2] == 0:
            raise PPNNError("training diverged in the first epoch (val_loss is not finite): lower the learning rate")
        net.load_state_dict(best_state)
        net.to("cpu").eval()
        return TrainResult(
            net=net, history=history, best_epoch=best[2], best_val_loss=best[0], best_val_mse_mm2=best[1],
            epochs_run=len(history), stopped=stopped, train_time_s=train_s, prep_time_s=prep_s,
            n_train_samples=int(n_tr), n_val_samples=int(x_va.shape[0]), n_train_tracks=n_train_t,
            n_val_tracks=n_val_t, num_threads=threads, config=config,
        )
    finally:
        torch.set_num_threads(old_threads)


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

