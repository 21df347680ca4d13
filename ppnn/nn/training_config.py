"""Training settings and outcome: recipes, :class:`TrainConfig`, :class:`TrainResult`.

Shared by both trainers (:func:`ppnn.nn.training.train` for the PPNN and
:func:`ppnn.nn.plus_training.train_plus` for PPNN+).  Recipes (:data:`RECIPES`):

* ``paper``: the study's settings, Adam at a fixed lr 1e-5, batch 32, 1000 epochs,
  no early stopping (meant for a GPU).
* ``fast``: the default, for a CPU: batch 2048, Adam with a one-cycle
  schedule (peak lr 3e-3), 40 epochs, one torch thread.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from ppnn.core.errors import PPNNError
from ppnn.nn.plus import BASELINES, PLUS_HIDDEN

__all__ = ["RECIPES", "SCHEDULES", "ARCHS", "TrainConfig", "TrainResult"]

#: recipe presets; every value can be overridden in TrainConfig.from_recipe
RECIPES: dict[str, dict[str, Any]] = {
    # one-cycle is its own stopping rule (its last, low-lr epochs give the best loss), so no
    # early stopping by default; one thread: OpenMP threads waiting for a busy core stall every
    # matrix product (docs/ppnn.md, Recipes)
    "fast": dict(epochs=40, batch_size=2048, lr=3e-3, schedule="onecycle", patience=None, num_threads=1),
    # the study: Adam, lr 1e-5, batch 32, 1000 epochs, no early stopping mentioned
    "paper": dict(epochs=1000, batch_size=32, lr=1e-5, schedule="constant", patience=None, num_threads=None),
}
SCHEDULES: tuple[str, ...] = ("constant", "onecycle", "cosine", "plateau")
#: network families: the study's PPNN (ppnn.nn.network) and PPNN+ (ppnn.nn.plus)
ARCHS: tuple[str, ...] = ("ppnn", "ppnn-plus")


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
        The fast recipe uses 1 (robust when other processes load the cores).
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
        if self.baseline not in BASELINES:
            raise bad("baseline", f"must be one of {list(BASELINES)}")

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
