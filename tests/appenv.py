"""A small, self-contained app environment (tests, screenshots, demos).

:func:`prepare_app_env` fills a folder with small default data sets (simulated
with ``protons`` primaries), a copy of the shipped models (or 2-epoch models
trained on the small sets where none is shipped for 200 / 230 MeV), and a
benchmark result, and returns the ``PPNN_APP_*`` environment that points the
app at it. Nothing under ``data/`` is written.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from ppnn.app import discovery
from ppnn.app.settings import REPO_ROOT, AppSettings

__all__ = ["prepare_app_env"]


def prepare_app_env(root: Path, *, protons: int = 4000, n_boot: int = 8,
                    datasets: tuple[str, ...] = ("water200_full", "water230_full"),
                    bench: dict | None = None, train_epochs: int = 2) -> dict[str, str]:
    """Prepare ``root`` and return the environment variables for the app.

    Parameters
    ----------
    root : Path
        Empty or reusable folder (``tracks/``, ``models/``, ``bench/`` are created).
    protons : int
        Primaries per default data set (``PPNN_APP_PROTONS``).
    n_boot : int
        Bootstrap replicates (``PPNN_APP_N_BOOT``).
    datasets : tuple of str
        Default data sets simulated up front (others are simulated by the app on demand).
    bench : dict, optional
        A benchmark result written to ``bench/timing.json`` (format of
        :mod:`ppnn.analysis.timing`); by default a small illustrative one is written.
    train_epochs : int
        Epochs of the stand-in models trained where no model is shipped (2: fast, poor).
    """
    root = Path(root)
    env = {
        "PPNN_APP_PROTONS": str(int(protons)),
        "PPNN_APP_DATA_DIR": str(root / "tracks"),
        "PPNN_APP_MODEL_DIR": str(root / "models"),
        "PPNN_APP_BENCH_DIR": str(root / "bench"),
        "PPNN_APP_N_BOOT": str(int(n_boot)),
    }
    s = AppSettings.from_env(env)
    for d in (s.data_dir, s.model_dir, s.bench_dir):
        d.mkdir(parents=True, exist_ok=True)

    from ppnn.sim.datasets import DEFAULT_DATASETS
    from ppnn.sim.transport import simulate_to_file

    for name in datasets:
        path = discovery.default_dataset_path(name, s)
        if not path.exists():
            simulate_to_file(dataclasses.replace(DEFAULT_DATASETS[name], n_protons=int(protons)), path)

    shipped = [m for m in discovery.list_models(REPO_ROOT / "data" / "models") if m.error is None]
    for m in shipped:
        if not (s.model_dir / m.name).exists():
            shutil.copytree(m.path, s.model_dir / m.name)
    have = {m.energy_MeV for m in discovery.list_models(s.model_dir) if m.error is None}
    from ppnn.nn.training import TrainConfig, train_to_dir

    for name in ("water200_full", "water230_full"):
        energy = float(DEFAULT_DATASETS[name].energy_MeV)
        if energy in have:
            continue
        path = discovery.default_dataset_path(name, s)
        if not path.exists():
            simulate_to_file(dataclasses.replace(DEFAULT_DATASETS[name], n_protons=int(protons)), path)
        train_to_dir(path, s.model_dir / f"ppnn-small-{name}",
                     TrainConfig.from_recipe("fast", epochs=int(train_epochs), seed=0),
                     progress=False)
        have.add(energy)

    result = bench or {
        "n_tracks": 100_000, "repeats": 3, "note": "illustrative numbers written by prepare_app_env",
        "methods": {m: {"min_s": t, "median_s": 1.1 * t, "max_s": 1.3 * t}
                    for m, t in (("mlp", 0.2), ("ppnn", 0.3), ("slp", 0.01))},
    }
    (s.bench_dir / "timing.json").write_text(json.dumps(result, indent=1))
    return env
