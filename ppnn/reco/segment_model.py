"""Make the shipped segment model: a random object family, its Monte Carlo samples, training, the model folder.

``train_segment_model(family, config, out_dir)`` draws the family (:mod:`ppnn.sim.random_objects`),
simulates its samples (:mod:`ppnn.reco.segment_samples`), trains the network
(:func:`ppnn.nn.segment_training.train_segment`) and writes ``model.safetensors`` and
``meta.json`` (the family, the recipe, the seeds, the times, the validation figures and the
history) atomically.  :data:`SEGMENT_RECIPE` is the shipped recipe (a CPU budget of at most
30 min of training on a 2-core machine).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from ppnn import __version__
from ppnn.nn.segment_net import save_segment_model
from ppnn.nn.segment_training import SegmentTrainResult, train_segment
from ppnn.nn.training_config import TrainConfig
from ppnn.reco.segment_samples import family_samples
from ppnn.sim.datasets import physics_fingerprint
from ppnn.sim.random_objects import ObjectFamily

__all__ = ["SEGMENT_MODEL_NAME", "SEGMENT_RECIPE", "segment_train_config", "train_segment_model"]

#: folder name of the shipped segment model (in ppnn/models)
SEGMENT_MODEL_NAME = "ppnn-plus-segment-full"
#: the shipped recipe: TrainConfig overrides of the "fast" recipe
SEGMENT_RECIPE: dict = dict(epochs=30, batch_size=4096, lr=3e-3, schedule="onecycle", time_limit_s=1500.0,
                            hidden=(64, 128, 128), num_threads=2)


def segment_train_config(**overrides: object) -> TrainConfig:
    """:data:`SEGMENT_RECIPE` (a "fast" recipe variant) with ``overrides``."""
    return TrainConfig.from_recipe("fast", arch="ppnn-plus", **{**SEGMENT_RECIPE, **overrides})


def train_segment_model(family: ObjectFamily, config: TrainConfig, out_dir: str | Path, *, overwrite: bool = False,
                        progress: bool = True, on_object: Callable[[int, int], None] | None = None
                        ) -> tuple[Path, SegmentTrainResult]:
    """Simulate, train and write a segment model; returns its folder and the training result."""
    t0 = time.perf_counter()
    samples = family_samples(family, progress=on_object)
    sim_s = time.perf_counter() - t0
    result = train_segment(samples.features, samples.targets, samples.n_tracks, config, progress=progress)
    meta = {
        "name": Path(out_dir).name,
        "physics": family.physics,
        "energy_range_MeV": list(family.energy_range_MeV),
        "software_version": __version__,
        "physics_fingerprint": physics_fingerprint(),
        "training_data": {"family": family.to_json_dict(), "tracks": samples.n_tracks,
                          "samples": int(samples.features.shape[0]), "simulation_s": round(sim_s, 1),
                          "hull": "the objects' faces (slab stacks): straight lines in air outside"},
        "training": {"config": config.to_json_dict(), "best_epoch": result.best_epoch,
                     "epochs_run": len(result.history), "train_time_s": round(result.train_time_s, 1),
                     "n_train_samples": result.n_train_samples, "n_val_samples": result.n_val_samples},
        "validation": result.validation,
        "history": result.history,
    }
    path = save_segment_model(out_dir, result.net, meta, overwrite=overwrite)
    return path, result
