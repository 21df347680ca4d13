"""Bounded Streamlit caches around library calls (the only place pages reach the library).

* ``st.cache_resource`` (shared, never copied, never mutated): track sets,
  loaded models, :class:`ppnn.eval.evaluation.Evaluation` objects, and the
  track explorer's figures (redrawn on every cut change: no copy per run).
* ``st.cache_data`` (copied per call) with ``max_entries``: summaries and
  figure tables, keyed on the file stamp (path, mtime, size) and widget values.

Cached functions never read widgets; objects that cannot be hashed are passed
as ``_arguments`` together with a hashable key.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import streamlit as st

from ppnn.analysis import calibration_figures, figure_views
from ppnn.analysis.history import history_from_meta, history_from_records
from ppnn.app import discovery
from ppnn.app.discovery import DatasetEntry
from ppnn.app.settings import AppSettings
from ppnn.app.store import BoundedStore
from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import DEFAULT_CUT, CutDefinition
from ppnn.eval import efficiency as eval_efficiency
from ppnn.eval.evaluation import Evaluation, evaluate_trackset
from ppnn.io.trackset import open_trackset, read_trackset, summarize_trackset
from ppnn.nn.modelio import HISTORY_FILE, load_model, read_history, read_meta
from ppnn.reco.registry import estimator_for_tracks
from ppnn.sim import datasets
from ppnn.sim.phantom import get_phantom
from ppnn.sim.transport import SimulationConfig, simulate_to_file

__all__ = [
    "Stamp",
    "stamp",
    "model_stamp",
    "ensure_dataset",
    "simulate_custom",
    "simulate_training_set",
    "summary",
    "dataset_meta",
    "first_tracks",
    "model",
    "EVALUATED_METHODS",
    "Estimators",
    "estimators",
    "has_evaluation",
    "method_evaluation",
    "merged_evaluation",
    "rmse_fig",
    "rmse_sigma_fig",
    "efficiency_curves",
    "efficiency_fig",
    "deviation_fig",
    "error_vs_deviation_fig",
    "delta_rmse_fig",
    "examples_fig",
    "track_fig",
    "true_x",
    "second_derivative_fig",
    "slab_fig",
    "timing_fig",
    "history_fig",
    "rmse_scatter_fig",
]

Stamp = tuple[str, int, int]


def stamp(path: Path) -> Stamp:
    """(path, mtime_ns, size): a cache key that changes when the file does."""
    st_ = os.stat(path)
    return (str(path), st_.st_mtime_ns, st_.st_size)


def model_stamp(model_dir: Path) -> Stamp:
    """Stamp of a model folder, from its ``meta.json`` and weights."""
    meta = os.stat(model_dir / "meta.json")
    weights = model_dir / "model.safetensors"
    size = os.stat(weights).st_size if weights.exists() else 0
    return (str(model_dir), meta.st_mtime_ns, meta.st_size + size)


# ---------------------------------------------------------------- data sets
def ensure_dataset(entry: DatasetEntry, settings: AppSettings,
                   progress: Callable[[int, int], None] | None = None) -> Path:
    """The data set's file, simulating a default data set if it is missing or stale.

    ``ppnn.sim.datasets.ensure_dataset`` (keyed on the configuration and the physics
    fingerprint), with ``PPNN_APP_PROTONS`` primaries into a size-tagged file when set.
    """
    if entry.exists:
        return entry.path
    if entry.kind != "default" or entry.default_name is None:
        raise FileNotFoundError(f"data set file {entry.path} does not exist")
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    return Path(datasets.ensure_dataset(entry.default_name, settings.data_dir, progress=progress,
                                        n_protons=settings.protons))


def simulate_custom(*, phantom: str, energy_MeV: float, physics: str, n_protons: int, seed: int,
                    settings: AppSettings, progress: Callable[[int, int], None] | None = None,
                    thickness_mm: float | None = None) -> Path:
    """Simulate a user-configured data set into ``sim-...h5`` (an existing one is reused: the simulation
    is deterministic for its configuration and seed), as ``ppnn simulate``: ``get_phantom(phantom,
    thickness_mm=)`` (water only; None or 200 mm: the default set-up and file name), ``SimulationConfig``,
    ``simulate_to_file``."""
    if thickness_mm is not None and not float(thickness_mm) > 0:
        raise PPNNError(f"water thickness must be > 0 mm, got {thickness_mm!r}")
    own_thickness = phantom == "water" and thickness_mm is not None and float(thickness_mm) != 200.0
    config = SimulationConfig(phantom=get_phantom(phantom, thickness_mm=float(thickness_mm) if own_thickness else None),
                              energy_MeV=float(energy_MeV), physics=physics, n_protons=int(n_protons), seed=int(seed))
    name = (f"sim-{phantom}{f'{float(thickness_mm):g}mm-' if own_thickness else ''}{energy_MeV:g}MeV-{physics}"
            f"-n{int(n_protons)}-s{int(seed)}.h5")
    path = settings.data_dir / name
    if path.is_file():
        return path
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    return Path(simulate_to_file(config, path, progress=progress or False))


def simulate_training_set(name: str, *, n_protons: int, seed: int, settings: AppSettings,
                          progress: Callable[[int, int], None] | None = None) -> Path:
    """A training set for default data set ``name``: ``ppnn.sim.datasets.training_config(name, n, seed)``
    (same set-up, seeds disjoint from the evaluation sets), simulated into
    ``train-<name>-n<N>-s<seed>.h5`` (an existing one is reused)."""

    path = settings.data_dir / f"train-{name}-n{int(n_protons)}-s{int(seed)}.h5"
    if path.is_file():
        return path
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    config = datasets.training_config(name, int(n_protons), int(seed))
    return Path(simulate_to_file(config, path, progress=progress or False))


@st.cache_data(max_entries=16, show_spinner=False)
def summary(file: Stamp) -> dict[str, Any]:
    """``ppnn.io.trackset.summarize_trackset`` (chunked) of a file."""

    return summarize_trackset(file[0])


@st.cache_data(max_entries=16, show_spinner=False)
def dataset_meta(file: Stamp) -> dict[str, Any]:
    """Energy, phantom, planes of a file from its attributes only."""
    return discovery.dataset_meta(Path(file[0]))


@st.cache_data(max_entries=16, show_spinner=False)
def first_tracks(file: Stamp, n: int) -> dict[str, np.ndarray]:
    """``z_mm``, ``x_mm``, ``y_mm`` and ``nuclear`` of the first ``n`` tracks (for a preview)."""

    ts = read_trackset(file[0], rows=slice(0, int(n)))
    return {"z_mm": ts.z_mm, "x_mm": ts.x_mm, "y_mm": ts.y_mm, "nuclear": ts.nuclear}


# ---------------------------------------------------------------- models
@st.cache_resource(max_entries=4, show_spinner="Loading model ...")
def model(model_dir: Stamp):
    """``ppnn.nn.modelio.load_model`` (in eval mode; shared, never mutated)."""

    return load_model(model_dir[0])


# ---------------------------------------------------------------- estimators and evaluation
#: methods evaluated once per (data set, model); the sidebar only filters what is shown
EVALUATED_METHODS: tuple[str, ...] = ("mlp", "ppnn", "ppnn-plus", "slp", "csp")


@dataclasses.dataclass(frozen=True)
class Estimators:
    """The estimators of one (data set, model) and what could not be built.

    Attributes
    ----------
    built : dict
        method -> estimator.
    missing : dict
        method -> why it is not available (shown on the page).
    notes : dict
        method -> which calibration it uses (the MLP: ``coefficients_for``'s note).
    """

    built: dict[str, Any]
    missing: dict[str, str]
    notes: dict[str, str]


@st.cache_resource(max_entries=24, show_spinner=False)
def _estimator(file: Stamp, method: str, model_dir: Stamp | None) -> tuple[Any, str | None, str | None]:
    """``(estimator or None, why not, calibration note)`` of one method on a data set
    (``ppnn.reco.registry.estimator_for_tracks``; ``model_dir``: the PPNN or PPNN+ model).

    One entry per method: a PPNN+ (torch) is built only when it is shown, so the first
    evaluation of MLP and PPNN (numba) does not import torch.
    """
    with open_trackset(file[0]) as tracks:
        try:
            est, note = estimator_for_tracks(method, tracks,
                                             model=model(model_dir) if model_dir is not None else None)
        except (PPNNError, OSError) as exc:  # the data set's or the model's fault: said on the page
            return None, str(exc), None
    if method == "mlp":
        return est, None, f"MLP calibration: {note} ({est.coefficients.source})"
    return est, None, None


def estimators(file: Stamp, model_dir: Stamp | None, plus_dir: Stamp | None = None,
               methods: tuple[str, ...] = EVALUATED_METHODS) -> Estimators:
    """The estimators of ``methods`` (default :data:`EVALUATED_METHODS`) on a data set.

    The MLP follows the library's calibration policy for the set (its energy, phantom,
    planes and recorded mean 1/(beta^2 p^2): the same as the CLI, so any simulated
    energy and phantom is calibrated); PPNN is built only when a model is given
    (``make_estimator`` / ``load_model`` refuse another energy or plane grid, and the
    reason is reported); PPNN+ likewise from ``plus_dir`` (the data set's shipped PPNN+,
    ``panels.resolve_plus_model``).  Each method is built once (:func:`_estimator`).
    """
    built: dict[str, Any] = {}
    missing: dict[str, str] = {}
    notes: dict[str, str] = {}
    for m in dict.fromkeys(methods):
        if m == "ppnn" and model_dir is None:
            missing[m] = "no compatible PPNN model selected"
            continue
        if m == "ppnn-plus" and plus_dir is None:
            missing[m] = "no shipped PPNN+ model fits this data set"
            continue
        est, why, note = _estimator(file, m, {"ppnn": model_dir, "ppnn-plus": plus_dir}.get(m))
        if est is None:
            missing[m] = str(why)
            continue
        built[m] = est
        if note is not None:
            notes[m] = note
    return Estimators(built=built, missing=missing, notes=notes)


@st.cache_resource(show_spinner=False)
def _evaluation_store():
    """The process-wide store of per-method evaluations (12 entries, about 15 MB each at 400 k tracks)."""

    return BoundedStore(max_items=12)


def _evaluation_key(file: Stamp, model_dir: Stamp | None, method: str, n_boot: int, cut: CutDefinition,
                    plus_dir: Stamp | None = None) -> tuple:
    """Key of one method's evaluation (the model matters only to PPNN and PPNN+; one per cut definition)."""
    mdir = {"ppnn": model_dir, "ppnn-plus": plus_dir}.get(method)
    return (file, mdir, method, int(n_boot), cut.key)


def has_evaluation(file: Stamp, model_dir: Stamp | None, method: str, n_boot: int,
                   cut: CutDefinition = DEFAULT_CUT, plus_dir: Stamp | None = None) -> bool:
    """Whether ``method_evaluation`` would return at once."""
    return _evaluation_key(file, model_dir, method, n_boot, cut, plus_dir) in _evaluation_store()


def method_evaluation(file: Stamp, model_dir: Stamp | None, method: str, n_boot: int,
                      progress: Callable[[int, int], None] | None = None, cut: CutDefinition = DEFAULT_CUT,
                      together: tuple[str, ...] = (), plus_dir: Stamp | None = None):
    """``ppnn.eval.evaluation.evaluate_trackset`` of one method on a data set (shared, never mutated).

    One entry per (data set, model, method, cut definition) in a bounded store: adding a
    method to the display evaluates only that method; the per-method evaluations share
    score, bins and bootstrap weights (same seed, same fits) and are merged by
    :meth:`ppnn.eval.evaluation.Evaluation.merge`.  ``together``: other methods about to be
    shown; those not stored yet are evaluated in the same pass (one read of the file, one
    set of cut fits and bootstrap weights: the same numbers as one by one) and stored under
    their own keys.  Should that pass fail, ``method`` is evaluated alone.
    """
    store = _evaluation_store()
    key = _evaluation_key(file, model_dir, method, n_boot, cut, plus_dir)
    found = store.get(key)
    if found is not None:
        return found
    ests = estimators(file, model_dir, plus_dir, (method, *together))
    if method not in ests.built:
        raise PPNNError(f"{method.upper()}: {ests.missing.get(method, 'not available')}")
    todo = [method] + [m for m in dict.fromkeys(together) if m != method and m in ests.built
                       and _evaluation_key(file, model_dir, m, n_boot, cut, plus_dir) not in store]

    def run(methods: list[str]):
        # the file, read block by block (not the whole set in memory: a fresh large array costs
        # page faults; the evaluation keeps only (N,) arrays and binned sums)
        return evaluate_trackset(file[0], {m: ests.built[m] for m in methods},
                                 dataset=discovery.dataset_label(Path(file[0])), seed=0, n_boot=int(n_boot),
                                 progress=progress, cut=cut)

    try:
        ev = run(todo)
    except PPNNError:
        if len(todo) == 1:
            raise
        todo = [method]  # one of the others failed: this method alone (the others say why when asked)
        ev = run(todo)
    for m in todo[1:]:
        store.put(_evaluation_key(file, model_dir, m, n_boot, cut, plus_dir), ev.select((m,)))
    return store.put(key, ev.select((method,)))


def merged_evaluation(file: Stamp, model_dir: Stamp | None, methods: tuple[str, ...], n_boot: int,
                      cut: CutDefinition = DEFAULT_CUT, plus_dir: Stamp | None = None):
    """The merged evaluation of ``methods`` under ``cut`` (stored too, so figure caches see one object)."""

    key = ("merged", file, model_dir, tuple(methods), int(n_boot), cut.key, plus_dir)
    return _evaluation_store().get_or_create(
        key, lambda: Evaluation.merge([method_evaluation(file, model_dir, m, n_boot, cut=cut, plus_dir=plus_dir)
                                       for m in methods]))


# ---------------------------------------------------------------- figures (bounded st.cache_data)
# ``keys`` identifies the evaluation(s) (file stamps, model stamp, methods, n_boot);
# the evaluation objects themselves are passed unhashed as ``_evs``.


@st.cache_data(max_entries=64, show_spinner=False)
def rmse_fig(keys: tuple, _evs: tuple, ks: tuple, methods: tuple, bands: bool):
    return figure_views.rmse_view(list(_evs), ks, methods, bands=bands)


@st.cache_data(max_entries=32, show_spinner=False)
def rmse_sigma_fig(keys: tuple, _evs: tuple, ks: tuple, methods: tuple, bands: bool):
    """``rmse_fig`` with the predicted sigma of the methods that have one (PPNN+) drawn beside their
    RMSE: ``(view, sigma table, sigma summary)`` (the last two None without one)."""
    view = figure_views.rmse_view(list(_evs), ks, methods, bands=bands)
    sig = calibration_figures.sigma_vs_depth_table(list(_evs), ks, methods)
    if not len(sig):
        return view, None, None
    calibration_figures.add_sigma_traces(view.figure, sig)
    return view, sig, calibration_figures.sigma_summary(sig)


@st.cache_data(max_entries=32, show_spinner=False)
def deviation_fig(keys: tuple, _evs: tuple, ks: tuple, direction: str):
    return figure_views.deviation_view(list(_evs), ks, direction=direction)


@st.cache_data(max_entries=64, show_spinner=False)
def error_vs_deviation_fig(keys: tuple, _ev, variable: str, methods: tuple, bin_width: float | None,
                           ks: tuple, direction: str, range_sigmas: float | None = None):
    return figure_views.error_vs_deviation_view(_ev, variable, methods, bin_width=bin_width, ks=ks,
                                                direction=direction, range_sigmas=range_sigmas)


# the track explorer's figures: st.cache_resource (shared, never mutated), not st.cache_data, whose copy
# (unpickling a plotly figure re-validates it) would cost every re-render of the page
@st.cache_resource(max_entries=32, show_spinner=False)
def delta_rmse_fig(keys: tuple, _ev, k: float, direction: str, bin_width_mm: float | None):
    return figure_views.delta_rmse_view(_ev, k, direction=direction, bin_width_mm=bin_width_mm)


def _rows_reader(file: Stamp):

    return lambda idx: read_trackset(file[0], rows=np.asarray(idx))


@st.cache_resource(max_entries=64, show_spinner=False)
def examples_fig(keys: tuple, _ev, file: Stamp, model_dir: Stamp | None, methods: tuple,
                 n_quantiles: int | str, seed: int, k: float | None):
    paths = figure_views.row_paths(_rows_reader(file), estimators(file, model_dir, None, methods).built, methods)
    return figure_views.example_tracks_view(_ev, paths, n_quantiles=n_quantiles, seed=seed, k=k)


@st.cache_resource(max_entries=64, show_spinner=False)
def track_fig(keys: tuple, _ev, file: Stamp, model_dir: Stamp | None, methods: tuple, index: int,
              plus_dir: Stamp | None = None):
    rows = _rows_reader(file)(np.array([int(index)]))
    return figure_views.single_track_view(_ev, rows, estimators(file, model_dir, plus_dir, methods).built, methods,
                                          int(index))


@st.cache_resource(max_entries=1, show_spinner="Reading the true tracks ...")
def true_x(file: Stamp) -> np.ndarray:
    """(N, P) true x of every track of a file (one file kept; shared, read-only)."""

    with open_trackset(file[0]) as reader:
        x = reader.read_fields(slice(0, reader.n_tracks), ("x_mm",))["x_mm"]
    x.setflags(write=False)
    return x


@st.cache_resource(max_entries=16, show_spinner="Computing second derivatives ...")  # shared: no copy per run
def second_derivative_fig(keys: tuple, _ev, file: Stamp, k: float | None, max_tracks: int | None):
    return figure_views.second_derivative_view(_ev, true_x(file), k=k, max_tracks=max_tracks)


@st.cache_data(max_entries=16, show_spinner=False)
def slab_fig(keys: tuple, _evs: tuple, k: float | None):
    return figure_views.slab_view(list(_evs), (k,), ci=_evs[0].ci)


@st.cache_data(max_entries=8, show_spinner=False)
def timing_fig(bench_file: Stamp | None, include_study: bool = True):

    bench = json.loads(Path(bench_file[0]).read_text()) if bench_file else None
    return figure_views.timing_view(bench, include_study=include_study)


@st.cache_data(max_entries=16, show_spinner=False)
def history_fig(model_dir: Stamp, log_y: bool = True):

    d = Path(model_dir[0])
    history = read_history(d) if (d / HISTORY_FILE).is_file() else None  # the one history reader
    return figure_views.history_view(history_from_records(history) if history else history_from_meta(read_meta(d)),
                                     log_y=log_y)


@st.cache_data(max_entries=32, show_spinner=False)
def rmse_scatter_fig(keys: tuple, _ev, variable: str, methods: tuple, direction: str, max_points: int):
    return figure_views.rmse_scatter_view(_ev, variable, methods, direction=direction, max_points=max_points)


# ---------------------------------------------------------------- efficiency curves (PPNN+'s learned filter)
@st.cache_resource(show_spinner=False)
def _efficiency_store():
    """The process-wide store of efficiency curves (4 entries of a few hundred kB)."""

    return BoundedStore(max_items=4)


#: the (method, filter) pairs of the efficiency figure: k-sigma cuts for MLP and PPNN, PPNN+'s own filter
EFFICIENCY_FILTERS: tuple[tuple[str, str], ...] = (("mlp", "core"), ("mlp", "rms"), ("ppnn", "core"),
                                                   ("ppnn", "rms"), ("ppnn-plus", "sigma"))


def efficiency_curves(file: Stamp, model_dir: Stamp | None, plus_dir: Stamp | None, methods: tuple, n_boot: int,
                      _progress: Callable[[int, int], None] | None = None):
    """``ppnn.eval.efficiency.efficiency_curves`` of the built ``methods`` (filters of
    :data:`EFFICIENCY_FILTERS`) on a data set (shared, never mutated); None when none is built."""
    ests = estimators(file, model_dir, plus_dir, tuple(methods))
    pairs = tuple(p for p in EFFICIENCY_FILTERS if p[0] in methods and p[0] in ests.built)
    if not pairs:
        return None
    key = (file, model_dir, plus_dir, pairs, int(n_boot))

    def build():
        ts = read_trackset(file[0])
        return eval_efficiency.efficiency_curves(ts, {m: ests.built[m] for m, _ in pairs}, pairs,
                                                 dataset=discovery.dataset_label(Path(file[0])),
                                                 n_boot=int(n_boot), seed=0, progress=_progress)

    return _efficiency_store().get_or_create(key, build)


@st.cache_data(max_entries=16, show_spinner=False)
def efficiency_fig(key: tuple, _curves, bands: bool = True):
    """``figure_views.efficiency_view`` of one :func:`efficiency_curves` result (``key``: its arguments)."""
    return figure_views.efficiency_view(_curves, bands=bands)
