"""Find track sets and models on disk, and check a model against a data set.

Reads only file names, HDF5 attributes (through :func:`ppnn.io.trackset.open_trackset`)
and ``meta.json``; it never loads weights or track arrays.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.app.settings import AppSettings
from ppnn.core.errors import ModelError
from ppnn.io.trackset import open_trackset
from ppnn.nn.compatibility import model_mismatches
from ppnn.nn.shipped import is_segment_model, select_shipped_model
from ppnn.sim.datasets import DEFAULT_DATASETS, dataset_config, dataset_is_current, dataset_path
from ppnn.sim.transport import plane_depths_mm

__all__ = [
    "PRIMARY_DATASET",
    "DatasetEntry",
    "ModelEntry",
    "dataset_label",
    "dataset_meta",
    "default_dataset_names",
    "default_dataset_path",
    "expected_meta",
    "list_bench_results",
    "list_datasets",
    "list_models",
    "model_compatibility",
    "preferred_model",
]

#: the data set of the home page's first figure (the study's 200 MeV water, full physics)
PRIMARY_DATASET = "water200_full"


@dataclass(frozen=True)
class DatasetEntry:
    """A data set the app can use.

    Attributes
    ----------
    key : str
        Stable identifier for pickers: the default name, or ``file:<file name>``.
    label : str
        What the picker shows.
    path : Path
        The HDF5 file (may not exist yet for a default data set).
    kind : str
        ``'default'`` (generated from ``DEFAULT_DATASETS``) or ``'file'``.
    default_name : str or None
        Name in ``DEFAULT_DATASETS`` for a default data set.
    protons : int or None
        Primaries of a default data set (``PPNN_APP_PROTONS``; None: the library's size).
    """

    key: str
    label: str
    path: Path
    kind: str
    default_name: str | None = None
    protons: int | None = None

    @property
    def exists(self) -> bool:
        """Whether the file is there and usable: a default set must be current (read from disk now)."""
        if not self.path.is_file():
            return False
        return self.default_name is None or _is_current(self.path, self.default_name, self.protons)

    @property
    def stale(self) -> bool:
        """A default set's file made by another configuration or older physics (simulated again when used)."""
        return self.path.is_file() and not self.exists


def _is_current(path: Path, name: str, protons: int | None) -> bool:
    """``ppnn.sim.datasets.dataset_is_current``, memoised on the file's stamp (read once per version)."""
    st_ = path.stat()
    return _is_current_at(str(path), st_.st_mtime_ns, st_.st_size, name, protons)


@functools.lru_cache(maxsize=64)
def _is_current_at(path: str, mtime_ns: int, size: int, name: str, protons: int | None) -> bool:
    return dataset_is_current(path, dataset_config(name, protons))


@dataclass(frozen=True)
class ModelEntry:
    """A model folder: ``meta`` parsed from ``meta.json`` or ``error`` saying why not."""

    name: str
    path: Path
    meta: dict = field(default_factory=dict)
    error: str | None = None

    @property
    def energy_MeV(self) -> float | None:
        value = self.meta.get("energy_MeV")
        return float(value) if isinstance(value, (int, float)) else None

    @property
    def phantom_name(self) -> str | None:
        ph = self.meta.get("phantom")
        if isinstance(ph, Mapping):
            return str(ph.get("name")) if ph.get("name") is not None else None
        return str(ph) if ph is not None else None


def default_dataset_names(settings: AppSettings) -> tuple[str, ...]:
    """Default data set names offered by the app (``PPNN_APP_DATASETS`` or all)."""
    names = tuple(DEFAULT_DATASETS)
    if settings.dataset_names:
        names = tuple(n for n in settings.dataset_names if n in names) or names
    # the primary data set (the study's main case) first: it is the app's default pick
    return tuple(sorted(names, key=lambda n: n != PRIMARY_DATASET))


def default_dataset_path(name: str, settings: AppSettings) -> Path:
    """Where the app keeps default data set ``name`` (``ppnn.sim.datasets.dataset_path``).

    With ``PPNN_APP_PROTONS`` set the file name carries the size
    (``water200_full-n5000.h5``) so small test data never shadows the full one.
    """
    return dataset_path(name, settings.data_dir, settings.protons)


def _is_default_file(path: Path, names: Iterable[str]) -> bool:
    stem = path.stem
    for n in names:
        if stem == n or (stem.startswith(n + "-n") and stem[len(n) + 2 :].isdigit()):
            return True
    return False


def list_datasets(settings: AppSettings) -> list[DatasetEntry]:
    """Default data sets (existing or not) followed by every other ``*.h5`` in the data folder."""
    names = default_dataset_names(settings)
    entries = []
    for n in names:
        path = default_dataset_path(n, settings)
        entry = DatasetEntry(key=n, label=n, path=path, kind="default", default_name=n, protons=settings.protons)
        if not entry.exists:
            label = f"{n} (outdated: simulated again when used)" if entry.stale else f"{n} (not generated yet)"
            entry = dataclasses.replace(entry, label=label)
        entries.append(entry)
    all_defaults = tuple(DEFAULT_DATASETS)
    if settings.data_dir.is_dir():
        for path in sorted(settings.data_dir.glob("*.h5")):
            if path.name.startswith(".") or _is_default_file(path, all_defaults):
                continue
            entries.append(DatasetEntry(key=f"file:{path.name}", label=path.name, path=path, kind="file"))
    return entries


def _folders(model_dir: Path | Sequence[Path]) -> tuple[Path, ...]:
    """One folder or several (``AppSettings.model_dirs``) as a tuple."""
    return (Path(model_dir),) if isinstance(model_dir, (str, Path)) else tuple(Path(d) for d in model_dir)


def list_models(model_dir: Path | Sequence[Path]) -> list[ModelEntry]:
    """Every sub-folder with a ``meta.json`` of ``model_dir`` (one folder, or several in order:
    ``AppSettings.model_dirs``, the user's then the shipped), sorted by name; hidden staging
    folders are skipped and a name found in two folders is taken from the first."""
    out: dict[str, ModelEntry] = {}
    for folder in _folders(model_dir):
        if not folder.is_dir():
            continue
        for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
            meta_path = sub / "meta.json"
            if sub.name in out or not meta_path.is_file() or is_segment_model(sub):
                continue  # a segment model (the learned path for any object): the library picks it itself
            try:
                meta = json.loads(meta_path.read_text())
                if not isinstance(meta, dict):
                    raise ValueError("meta.json is not a JSON object")
                out[sub.name] = ModelEntry(name=sub.name, path=sub, meta=meta)
            except (OSError, ValueError) as exc:
                out[sub.name] = ModelEntry(name=sub.name, path=sub, error=f"meta.json unreadable: {exc}")
    return [out[k] for k in sorted(out)]


def model_compatibility(
    model: ModelEntry,
    *,
    energy_MeV: float | None,
    z_mm: Sequence[float] | np.ndarray | None,
    phantom_name: str | None = None,
) -> tuple[bool, list[str]]:
    """Whether ``model`` may be applied to a data set, and why not / what to flag.

    Returns
    -------
    usable : bool
        False when :func:`ppnn.nn.compatibility.model_mismatches` finds the energy or the
        plane depths differ: such a model is refused (``ppnn.nn.modelio.load_model``
        refuses it by the same rule).
    notes : list of str
        Reasons for refusal, and warnings (other phantom) that do not refuse.
    """
    notes: list[str] = []
    usable = True
    if model.error:
        return False, [model.error]
    z_model = model.meta.get("z_mm")
    for m in model_mismatches(model_energy_MeV=model.energy_MeV, z_mm=z_mm,
                              model_z_mm=z_model if isinstance(z_model, list) else None, energy_MeV=energy_MeV):
        usable = False
        notes.append(f"trained at {m.model:g} MeV, data set is {m.data:g} MeV" if m.kind == "energy" else
                     f"model has {m.model} planes, data set has {m.data}" if m.kind == "plane_count" else
                     f"plane depths differ (model 0..{m.model:g} mm, data 0..{m.data:g} mm)")
    if phantom_name and model.phantom_name and model.phantom_name != phantom_name:
        notes.append(f"trained on phantom {model.phantom_name!r}, data set phantom is {phantom_name!r}")
    return usable, notes


def dataset_meta(path: Path) -> dict[str, Any]:
    """Light metadata of a track set (energy, phantom name, z_mm, counts) from its attributes."""
    with open_trackset(path) as reader:
        meta = reader.meta
        phantom = meta.phantom if isinstance(meta.phantom, Mapping) else {}
        beta = reader.mean_inv_beta2p2_MeV2
        return {
            "energy_MeV": float(meta.energy_MeV),
            "phantom": dict(phantom),
            "phantom_name": phantom.get("name"),
            "physics": meta.physics,
            "z_mm": np.asarray(reader.z_mm, dtype=float),
            "n_tracks": int(reader.n_tracks),
            "n_planes": int(reader.n_planes),
            "source": meta.source,
            "seed": meta.seed,
            "mean_inv_beta2p2_MeV2": None if beta is None else np.asarray(beta, dtype=float),
        }


def _is_timing_result(path: Path) -> bool:
    try:
        with open(path) as fh:
            d = json.load(fh)
    except (OSError, ValueError):
        return False
    return isinstance(d, dict) and isinstance(d.get("methods"), dict)


def list_bench_results(folder: Path) -> list[Path]:
    """Timing results of ``ppnn bench`` (``folder/**/*.json`` holding a ``methods`` mapping), newest first."""
    if not folder.is_dir():
        return []
    found = [p for p in folder.rglob("*.json") if not p.name.startswith(".") and _is_timing_result(p)]
    return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)


def dataset_label(path: Path) -> str:
    """Name shown in figures: the default data set's name (size tag dropped) or the file stem."""
    stem = Path(path).stem
    for n in DEFAULT_DATASETS:
        if _is_default_file(Path(path), (n,)):
            return n
    return stem


def expected_meta(entry: DatasetEntry, settings: AppSettings) -> dict[str, Any] | None:
    """What :func:`dataset_meta` will say of a default data set, from its configuration.

    For a default set not generated yet (or stale), so the sidebar can pick its model
    before the simulation runs; None for a user file.
    """
    if entry.kind != "default" or entry.default_name is None:
        return None
    config = dataset_config(entry.default_name, settings.protons)
    phantom = config.phantom.to_json_dict()
    return {
        "energy_MeV": float(config.energy_MeV),
        "phantom": phantom,
        "phantom_name": phantom.get("name"),
        "physics": config.physics,
        "z_mm": plane_depths_mm(config.phantom.thickness_mm, config.plane_spacing_mm),
    }


def preferred_model(models: Sequence[ModelEntry], dmeta: Mapping[str, Any], model_dir: Path | Sequence[Path],
                    *, arch: str = "ppnn") -> ModelEntry:
    """The default model for a data set: ``ppnn.nn.shipped.select_shipped_model`` over ``model_dir``.

    The rule the CLI follows too (energy, plane grid, phantom with the study's water
    fallback, EM vs full physics, the linear-baseline form first). ``dmeta`` is
    :func:`dataset_meta` (or :func:`expected_meta`). With several folders
    (``AppSettings.model_dirs``) the first folder holding a fitting model gives it: a
    model of the user's that fits comes before a shipped one. ``arch`` as
    ``select_shipped_model`` (``"ppnn-plus"``: the PPNN+ models).

    Raises
    ------
    ModelError
        No model fits (the message of the last folder: which criterion failed and what there is).
    """
    error: ModelError | None = None
    for folder in _folders(model_dir):
        try:
            path = select_shipped_model(energy_MeV=dmeta["energy_MeV"], z_mm=dmeta["z_mm"], phantom=dmeta["phantom"],
                                        physics=str(dmeta["physics"]), models_dir=folder, arch=arch)
        except ModelError as exc:
            error = exc
            continue
        chosen = Path(path).resolve()
        entry = next((m for m in models if m.path.resolve() == chosen), None)
        if entry is None:
            raise ModelError(f"model {chosen.name}: its meta.json is not readable")
        return entry
    raise error if error is not None else ModelError("no model folder to choose a PPNN model from")
