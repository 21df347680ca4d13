"""Training from the app: a live loss history and a call of :func:`ppnn.nn.training.train_to_dir`."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.analysis.history import history_figure, history_table
from ppnn.nn.training import RECIPES, TrainConfig, train_to_dir

__all__ = ["LiveHistory", "RECIPE_HELP", "recipe_help", "train_model"]


def recipe_help(recipe: str) -> str:
    """What a training recipe does, read from ``ppnn.nn.training.RECIPES`` (so the help stays true)."""
    r = RECIPES[recipe]
    schedule = {"onecycle": f"one-cycle lr (peak {r['lr']:g})", "constant": f"constant lr {r['lr']:g}",
                "cosine": f"cosine lr from {r['lr']:g}", "plateau": f"lr {r['lr']:g}, reduced on plateaus"}
    stop = (f"stops early after {r['patience']} epochs without improvement" if r.get("patience")
            else "no early stopping: runs every epoch asked for")
    return f"batch {r['batch_size']}, {schedule.get(r['schedule'], r['schedule'])}, {stop}"


#: recipe -> one-line help, for the Train page
RECIPE_HELP: dict[str, str] = {name: recipe_help(name) for name in RECIPES}


@dataclass
class LiveHistory:
    """Per-epoch losses collected during training, drawn with the analysis history figure."""

    total_epochs: int
    epochs: list[int] = field(default_factory=list)
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)

    def add(self, epoch: int, train_loss: float, val_loss: float) -> None:
        self.epochs.append(int(epoch))
        self.train_loss.append(float(train_loss))
        self.val_loss.append(float(val_loss))

    def figure(self) -> Any:
        """``ppnn.analysis.history.history_figure`` of the losses so far (None before epoch 1)."""
        if not self.epochs:
            return None
        df = history_table(np.asarray(self.train_loss), np.asarray(self.val_loss), np.asarray(self.epochs))
        fig = history_figure(df, title=f"Training: epoch {self.epochs[-1]} of at most {self.total_epochs}")
        fig.update_xaxes(range=[0.5, max(self.total_epochs, 1) + 0.5])
        return fig


def train_model(
    track_path: Path,
    out_dir: Path,
    *,
    recipe: str,
    epochs: int,
    seed: int,
    max_tracks: int | None,
    on_epoch: Callable[[int, float, float], bool | None] | None = None,
) -> tuple[Path, dict]:
    """Train with ``TrainConfig.from_recipe(recipe, epochs=..., seed=..., max_tracks=...)`` and save.

    Returns the model folder and a small summary (best epoch, validation RMSE in mm, time).
    ``train_to_dir`` refuses an existing model folder, so nothing is overwritten.
    """
    config = TrainConfig.from_recipe(recipe, epochs=int(epochs), seed=int(seed), max_tracks=max_tracks)
    saved, result = train_to_dir(track_path, out_dir, config, on_epoch=on_epoch, progress=False)
    return Path(saved), {
        "best_epoch": result.best_epoch,
        "val_rmse_mm": math.sqrt(result.best_val_mse_mm2),
        "train_time_s": result.train_time_s,
        "epochs_run": result.epochs_run,
        "stopped": result.stopped,
    }
