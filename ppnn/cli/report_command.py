"""``python -m ppnn report --out DIR``: every figure and table of the study, headless.

Uses the default data sets (``ppnn.sim.datasets.ensure_dataset``: simulated and cached
when missing), the shipped PPNN models (``ppnn/models/<name>``, package data) and the built-in
MLP coefficients; evaluates each data set once (:func:`ppnn.eval.evaluation.
evaluate_trackset`; the figures' sigma cuts as ``--cut-sigma`` and ``--cut-vars`` say),
builds the figures (:func:`ppnn.analysis.report.build_report`) and writes PNG/SVG/PDF,
CSV, ``index.md``, ``index.html`` and ``key_numbers.json``.  Unless
``--no-reproduction``, each data set is evaluated under the four cut definitions from
one reconstruction (:func:`ppnn.eval.evaluation.evaluate_cut_definitions`) for the
reproduction table (``tab-reproduction``: the study's claims beside ours; speed from
``--bench``, else ``bench/results/latest.json`` when present).
A figure whose inputs are missing (no model, no data set, no chromium) is skipped
with the reason in the index and on stderr; the command still succeeds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from ppnn.cli import pathcheck
from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import ALL_CUT_DEFINITIONS, CUT_SIGMAS, CUT_VARIABLE_SETS, CutDefinition  # numpy only

# The library is imported inside the functions: `ppnn --help` imports every command module
# (ppnn.cli.main), and plotly, pandas and torch (about 6 s together, python -X importtime)
# would otherwise be paid by every --help.

__all__ = ["HELP", "add_arguments", "run", "FIGURES_OF", "DEFAULT_BENCH", "DEFAULT_SCANNER_QUALITY"]

HELP = "regenerate every figure and table of the study (PNG/SVG/PDF/CSV + index.html) headlessly"

#: benchmark result read for the reproduction table's speed claims when --bench is not given
DEFAULT_BENCH = Path("bench/results/latest.json")
#: result of scripts/train_scanner_ppnn.py read for fig-scanner when present
DEFAULT_SCANNER_QUALITY = Path("docs/scanner_quality.json")
#: the data sets of the report -> the figures made from each.  Each set's PPNN is the shipped
#: model of the study's pairing (:func:`ppnn.nn.shipped.select_shipped_model`, ``pairing="study"``):
#: the network trained on full physics (QGSP_BIC) at 200 MeV on both 200 MeV test sets, and a
#: 230 MeV water network on the water and slab phantoms.
FIGURES_OF: dict[str, tuple[str, ...]] = {
    "water200_em": ("fig-rmse", "fig-delta"),
    "water200_full": ("fig-rmse", "fig-delta", "fig-delta-error-a", "fig-delta-error-b", "fig-delta-rmse",
                      "fig-examples-a", "fig-examples-b", "fig-second-der"),
    "water230_full": ("fig-230mev",),
    "slab230_full": ("fig-230mev",),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--protons", type=int, default=None, metavar="N",
                        help="N primaries per data set: the first N tracks of a cached default set, else a "
                             "smaller simulation with the same seed (default: the full sets; --quick: 20000)")
    parser.add_argument("--quick", action="store_true",
                        help="small and fast: 20000 tracks per data set, 16 bootstrap replicates")
    parser.add_argument("--data-dir", default="data/tracks", help="track-set cache (default data/tracks)")
    parser.add_argument("--model-dir", default=None,
                        help="folder of the PPNN models (default: the shipped models, ppnn.nn.shipped.SHIPPED_MODELS_DIR)")
    parser.add_argument("--datasets", default=",".join(FIGURES_OF),
                        help="comma-separated data sets to use (default: all four)")
    parser.add_argument("--methods", default="mlp,ppnn,ppnn-plus",
                        help="estimators (default mlp,ppnn,ppnn-plus; slp, csp, mlp-reference on request); with "
                             "ppnn-plus (the shipped PPNN+ of each set) also the efficiency curves and the "
                             "reliability diagram")
    parser.add_argument("--n-boot", type=int, default=None, help="bootstrap replicates (default 64, --quick 16)")
    parser.add_argument("--seed", type=int, default=0, help="seed of bootstrap and example picks")
    parser.add_argument("--bench", metavar="BENCH.json", help="benchmark result (ppnn bench) for sec-times")
    parser.add_argument("--cut-sigma", default="core", choices=list(CUT_SIGMAS),
                        help="sigma of the figures' cuts: core (fitted core Gaussian, default) or rms "
                             "(standard deviation of the whole distribution)")
    parser.add_argument("--cut-vars", default="all", choices=list(CUT_VARIABLE_SETS),
                        help="variables of the figures' cuts: all (exit energy, dtheta, dphi; default) or "
                             "study (exit energy and the angle of the projection evaluated)")
    parser.add_argument("--no-reproduction", action="store_true",
                        help="skip the reproduction table (one evaluation per data set instead of four "
                             "cut definitions)")
    parser.add_argument("--formats", default="auto",
                        help="image formats: auto (png,svg,pdf when chromium is found), none, or a list")
    parser.add_argument("--no-simulate", action="store_true", help="never simulate a missing data set")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _load_dataset(name: str, args: argparse.Namespace, n_protons: int | None, progress: bool):
    """Track set ``name``, or raise with the reason.

    Without ``n_protons``: the default data set (``ensure_dataset``: simulated and
    cached when missing).  With ``n_protons``: the first ``n_protons`` tracks of
    the cached default set when it exists, else a smaller simulation of the same
    set-up and seed with ``n_protons`` primaries, cached as
    ``<data-dir>/<name>-n<N>.h5``.
    """
    from ppnn.io.trackset import read_trackset
    from ppnn.reco.pipeline import progress_callback
    from ppnn.sim.datasets import DEFAULT_DATASETS, dataset_path, ensure_dataset
    from ppnn.sim.transport import simulate_to_file

    path = dataset_path(name, args.data_dir)
    small = Path(args.data_dir) / f"{name}-n{n_protons}.h5"
    if path.exists() and n_protons is not None:
        with_rows = slice(0, n_protons)
        return read_trackset(path, rows=with_rows) if _n_tracks(path) > n_protons else read_trackset(path)
    if n_protons is not None and small.exists():
        return read_trackset(small)
    if args.no_simulate:
        raise PPNNError(f"data set {name!r} not cached at {path} and --no-simulate given")
    cb, close = progress_callback(f"simulate {name}", progress)
    try:
        if n_protons is None:
            path = ensure_dataset(name, data_dir=args.data_dir, progress=cb)
        else:
            config = dataclasses.replace(DEFAULT_DATASETS[name], n_protons=int(n_protons))
            path = simulate_to_file(config, small, progress=cb)
    finally:
        close()
    return read_trackset(path)


def _n_tracks(path: Path) -> int:
    from ppnn.io.trackset import open_trackset

    with open_trackset(path) as r:
        return int(r.n_tracks)


def _estimators(ts, methods: list[str], args: argparse.Namespace) -> tuple[dict, dict]:
    """``({method: estimator}, {method: reason skipped})``: the registry's estimators for the
    track set (:func:`ppnn.reco.registry.estimator_for_tracks`, MLP calibration policy included)."""
    from ppnn.nn.shipped import select_shipped_model
    from ppnn.reco.registry import estimator_for_tracks

    ests, why = {}, {}
    for m in methods:
        model_dir = None
        if m in ("ppnn", "ppnn-plus"):
            # PPNN+: the set's shipped PPNN+ (the rule of `reconstruct --method ppnn-plus`);
            # PPNN: the study's pairing, the full-physics network on every set
            rule = {"arch": "ppnn-plus"} if m == "ppnn-plus" else {"pairing": "study"}
            try:
                model_dir = select_shipped_model(energy_MeV=ts.meta.energy_MeV, z_mm=ts.z_mm, phantom=ts.meta.phantom,
                                                 physics=ts.meta.physics, models_dir=Path(args.model_dir), **rule)
            except PPNNError as exc:
                why[m] = f"no {'PPNN+' if m == 'ppnn-plus' else 'PPNN'}: {exc}"
                continue
        try:
            ests[m], _ = estimator_for_tracks(m, ts, model=model_dir)
        except (PPNNError, FileNotFoundError) as exc:
            why[m] = f"{m}: {exc}"
    return ests, why


@dataclasses.dataclass(frozen=True)
class _Settings:
    """The report's settings from the command line (checked)."""

    n_rows: int | None
    n_boot: int
    methods: list[str]
    datasets: list[str]
    formats: tuple[str, ...] | None
    cut: CutDefinition
    definitions: tuple[CutDefinition, ...]
    reproduce: bool


def _settings(args: argparse.Namespace) -> _Settings:
    """Check the folders and options; raise ``PPNNError`` naming the option at fault."""
    if args.model_dir is None:
        from ppnn.nn.shipped import SHIPPED_MODELS_DIR

        args.model_dir = str(SHIPPED_MODELS_DIR)
    pathcheck.output_dir(args.out, option="--out")
    pathcheck.output_dir(args.data_dir, option="--data-dir")  # a cache: simulated sets are written there
    # no model folder: the PPNN figures are skipped with the reason (module docstring)
    pathcheck.input_dir(args.model_dir, option="--model-dir", missing_ok=True)
    if args.bench:
        pathcheck.input_file(args.bench, option="--bench", kind="json")
    n_rows = args.protons if args.protons is not None else (20_000 if args.quick else None)
    if n_rows is not None and n_rows < 100:
        raise PPNNError(f"--protons must be at least 100, got {n_rows}")
    n_boot = args.n_boot if args.n_boot is not None else (16 if args.quick else 64)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    datasets = [d.strip() for d in args.datasets.split(",") if d.strip()]
    unknown = [d for d in datasets if d not in FIGURES_OF]
    if unknown:
        raise PPNNError(f"--datasets: unknown {unknown}; expected some of {', '.join(FIGURES_OF)}")
    if args.formats == "auto":
        formats = None
    elif args.formats == "none":
        formats = ()
    else:
        formats = tuple(f.strip() for f in args.formats.split(",") if f.strip())
    cut = CutDefinition(args.cut_sigma, args.cut_vars)
    reproduce = not args.no_reproduction
    definitions = tuple(dict.fromkeys((cut, *ALL_CUT_DEFINITIONS))) if reproduce else (cut,)
    return _Settings(n_rows=n_rows, n_boot=n_boot, methods=methods, datasets=datasets, formats=formats, cut=cut,
                     definitions=definitions, reproduce=reproduce)


def _evaluate_dataset(name: str, args: argparse.Namespace, st: _Settings, inputs, notes: dict[str, str]) -> None:
    """Load, reconstruct and evaluate data set ``name`` into ``inputs``; reasons for what is missing into ``notes``."""
    from ppnn.eval.calibration import calibration
    from ppnn.eval.efficiency import efficiency_curves
    from ppnn.eval.evaluation import evaluate_cut_definitions
    from ppnn.eval.reproduction import summarise_evaluation
    from ppnn.reco.pipeline import progress_callback

    progress = not args.no_progress
    try:
        ts = _load_dataset(name, args, st.n_rows, progress)
    except (PPNNError, OSError) as exc:
        notes[name] = str(exc)
        print(f"ppnn report: skipping data set {name}: {exc}", file=sys.stderr)
        return
    ests, why = _estimators(ts, st.methods, args)
    for m, reason in why.items():
        print(f"ppnn report: {name}: no {m}: {reason}", file=sys.stderr)
        notes[f"{name}/{m}"] = reason
    if not ests:
        return
    cb, close = progress_callback(f"evaluate {name}", progress)
    try:
        evs = evaluate_cut_definitions(ts, ests, st.definitions, dataset=name, seed=args.seed, n_boot=st.n_boot,
                                       progress=cb)
    finally:
        close()
    inputs.evaluations[name] = evs[st.cut]
    if st.reproduce and all(m in ests for m in ("mlp", "ppnn")):
        inputs.reproduction[name] = {d.key: summarise_evaluation(ev) for d, ev in evs.items()}
    elif st.reproduce:
        notes[f"{name}/reproduction"] = "the reproduction table needs the mlp and ppnn methods"
    del evs  # the other definitions' binned sums: summarised
    if name == inputs.full_dataset:
        inputs.tracks[name] = ts
        inputs.estimators[name] = ests
        pairs = [(m, f) for m, f in (("mlp", "core"), ("mlp", "rms"), ("ppnn", "core"), ("ppnn", "rms"),
                                     ("ppnn-plus", "sigma")) if m in ests]
        if pairs:  # RMSE vs fraction kept: k-sigma cuts and PPNN+'s learned filter
            cb, close = progress_callback(f"efficiency curves {name}", progress)
            try:
                inputs.efficiency = efficiency_curves(ts, ests, pairs, dataset=name, n_boot=st.n_boot,
                                                      seed=args.seed, progress=cb)
            finally:
                close()
    if "ppnn-plus" in ests:  # the reliability diagram of PPNN+'s predicted sigmas
        inputs.calibrations[name] = calibration(ts, ests["ppnn-plus"], method="ppnn-plus", dataset=name)


def _histories(inputs, args: argparse.Namespace, notes: dict[str, str]) -> None:
    """The training histories of the report's PPNN models (one per model, in name order)."""
    from ppnn.analysis.history import history_from_model_dir
    from ppnn.nn.shipped import select_dataset_model

    models: dict[str, Path] = {}
    for name in FIGURES_OF:
        try:
            path = select_dataset_model(name, models_dir=Path(args.model_dir), pairing="study")
        except PPNNError as exc:
            notes[f"history/{name}"] = str(exc)
            continue
        models[Path(path).name] = Path(path)
    for model in sorted(models):
        try:
            inputs.histories[model] = history_from_model_dir(models[model])
        except PPNNError as exc:
            notes[f"history/{model}"] = str(exc)
    if not inputs.histories:
        inputs.skipped["fig-ppnn-hist"] = "; ".join(dict.fromkeys(
            v for k, v in notes.items() if k.startswith("history/"))) or "no model history found"


def _read_bench(inputs, args: argparse.Namespace, st: _Settings, notes: dict[str, str]) -> str | None:
    """The benchmark results into ``inputs``; returns the file of the reproduction table's speed claims."""
    if args.bench:
        try:
            inputs.bench = json.loads(Path(args.bench).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise PPNNError(f"--bench {args.bench}: cannot read benchmark JSON ({exc})") from None
    repro_bench = args.bench
    if st.reproduce and inputs.bench is None and DEFAULT_BENCH.is_file():
        try:  # the speed claims of the reproduction table from the committed benchmark result
            inputs.reproduction_bench = json.loads(DEFAULT_BENCH.read_text())
            repro_bench = str(DEFAULT_BENCH)
        except (OSError, json.JSONDecodeError) as exc:
            notes["reproduction/bench"] = f"{DEFAULT_BENCH}: {exc}"
    return repro_bench


def _read_dose(inputs) -> None:
    """The committed equal-dose benchmark (fig-dose) into ``inputs``."""
    from ppnn.analysis.dose_study import SHIPPED_DOSE_RESULTS, read_dose_results

    if SHIPPED_DOSE_RESULTS.is_file():
        try:
            inputs.dose = read_dose_results(SHIPPED_DOSE_RESULTS)
        except PPNNError as exc:
            inputs.skipped["fig-dose"] = str(exc)
    else:
        inputs.skipped["fig-dose"] = f"{SHIPPED_DOSE_RESULTS} not found (bench/bench_dose.py)"


def _read_scanner_quality(inputs) -> None:
    """The committed comparison on a scanner's measured inputs (fig-scanner) into ``inputs``."""
    if DEFAULT_SCANNER_QUALITY.is_file():
        try:
            inputs.scanner_quality = json.loads(DEFAULT_SCANNER_QUALITY.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            inputs.skipped["fig-scanner"] = f"{DEFAULT_SCANNER_QUALITY}: {exc}"
    else:
        inputs.skipped["fig-scanner"] = f"{DEFAULT_SCANNER_QUALITY} not found (scripts/train_scanner_ppnn.py)"


def _skipped_reasons(inputs, st: _Settings, notes: dict[str, str]) -> None:
    """Why figures are missing: the first data-set problem that explains each."""
    for name, figs in FIGURES_OF.items():
        reason = notes.get(name) or notes.get(f"{name}/ppnn")
        if reason is None and name not in st.datasets:
            reason = f"data set {name} not requested (--datasets)"
        if reason:
            for fid in figs:
                if fid == "fig-rmse" or fid == "fig-delta":
                    continue  # these use whichever of EM / full exists
                inputs.skipped.setdefault(fid, reason)


def _skipped_tables(inputs, st: _Settings, notes: dict[str, str]) -> None:
    """Why the reproduction table, the efficiency curves and the reliability diagram are missing."""
    if st.reproduce and not inputs.reproduction:
        inputs.skipped.setdefault("tab-reproduction", "; ".join(
            v for k, v in notes.items() if k.endswith("/reproduction")) or "no data set evaluated")
    elif not st.reproduce:
        inputs.skipped["tab-reproduction"] = "--no-reproduction given"
    if inputs.efficiency is None:
        inputs.skipped.setdefault("fig-efficiency", notes.get(inputs.full_dataset) or
                                  f"data set {inputs.full_dataset} not evaluated with mlp, ppnn or ppnn-plus")
    if not inputs.calibrations:
        inputs.skipped.setdefault("fig-reliability", "; ".join(
            v for k, v in notes.items() if k.endswith("/ppnn-plus")) or "ppnn-plus not among --methods")


def run(args: argparse.Namespace) -> int:
    """Run the report; returns 0 when the report folder was written."""
    from ppnn import __version__
    from ppnn.analysis.report import ReportInputs, build_report, write_report

    t0 = time.perf_counter()
    st = _settings(args)
    inputs = ReportInputs(cut=st.cut)
    notes: dict[str, str] = {}
    for name in st.datasets:
        _evaluate_dataset(name, args, st, inputs, notes)
    _skipped_reasons(inputs, st, notes)
    _histories(inputs, args, notes)
    repro_bench = _read_bench(inputs, args, st, notes)
    _skipped_tables(inputs, st, notes)
    _read_scanner_quality(inputs)
    _read_dose(inputs)
    result = build_report(inputs, seed=args.seed)
    meta = {"ppnn_version": __version__, "seed": args.seed, "n_boot": st.n_boot,
            "tracks_per_dataset": st.n_rows if st.n_rows is not None else "all", "methods": ",".join(st.methods),
            "datasets": ",".join(f"{k} ({v.n_tracks} tracks)" for k, v in inputs.evaluations.items()) or "none",
            "bench": args.bench or "none (study numbers only)",
            "cut_definition": st.cut.label,
            "reproduction": (f"four cut definitions, speed from {repro_bench or 'no benchmark'}" if st.reproduce
                             else "skipped (--no-reproduction)")}
    written = write_report(result, args.out, formats=st.formats, meta=meta)
    for fid, why in result.skipped.items():
        print(f"ppnn report: skipped {fid}: {why}", file=sys.stderr)
    print(f"ppnn report: {len(result.items)} figures, {len(written)} files in {args.out} "
          f"({time.perf_counter() - t0:.1f} s); open {Path(args.out) / 'index.html'}")
    return 0
