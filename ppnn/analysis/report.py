"""Assemble every figure of the study from evaluations, and write the report folder.

:func:`build_report` turns :class:`ReportInputs` (evaluations per data set, the
track sets for the example/second-derivative figures, model histories, benchmark
result) into a list of :class:`ppnn.analysis.export.FigureExport` plus the key
numbers; a figure whose inputs are missing is listed in ``skipped`` with the
reason instead.  :func:`write_report` exports them (PNG/SVG/PDF/CSV) and writes
``index.md``, ``index.html`` and ``key_numbers.json``.

Figure ids (from the study's labels): ``fig-rmse``, ``fig-ppnn-hist``,
``fig-delta``, ``fig-delta-error-a`` (dtheta), ``fig-delta-error-b`` (dx),
``fig-delta-rmse``, ``fig-examples-a`` (10 quantiles), ``fig-examples-b``
(quartiles, last split), ``fig-second-der``, ``fig-230mev``, ``sec-times``; PPNN+
(the estimator that predicts its own uncertainty): its curves in ``fig-rmse`` when evaluated, ``fig-efficiency`` (RMSE vs
fraction of protons kept: MLP and PPNN with k-sigma cuts, PPNN+ with its learned filter;
figure and table) and ``fig-reliability`` (predicted vs observed coverage); and
``tab-reproduction``: the study's quantitative claims beside ours under the four
cut definitions (:mod:`ppnn.eval.reproduction`, :mod:`ppnn.analysis.reproduction_table`); and
``fig-scanner`` (a real scanner): the study's PPNN (trained on ideal data) on a scanner's measured
inputs beside the PPNN trained on that scanner and the tracker-aware MLP
(:func:`ppnn.analysis.scanner_figures.degradation_figure`, from the result file of
``scripts/train_scanner_ppnn.py``).
Each figure is drawn by the function :data:`ppnn.analysis.figure_views.FIGURE_VIEWS` names for
its id (the app draws with the same functions); :data:`REPORT_FIGURES` lists the report's
figures in order with the builder that takes them from :class:`ReportInputs`.
The sigma cuts of the figures follow ``ReportInputs.cut`` (a
:class:`~ppnn.eval.cuts.CutDefinition`: the evaluations are built with it, and the
dtheta / dx sigma lines of the per-track figures use its sigma).
"""

from __future__ import annotations

import html
import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ppnn.analysis import examples as ex, figure_views as fv, second_derivative as sd
from ppnn.eval.cuts import DEFAULT_CUT, CutDefinition
from ppnn.eval.evaluation import Evaluation
from ppnn.eval.reproduction import CutSummary, most_likely_definition, reproduction_table
from ppnn.analysis.export import FigureExport, check_export_available, export_all
from ppnn.core.errors import PPNNError
from ppnn.core.gaussian import fit_gaussian
from ppnn.io.atomic import write_text_atomic

__all__ = ["ReportInputs", "ReportResult", "build_report", "write_report", "FIGURE_TITLES", "REPORT_FIGURES"]

#: figure id -> the function that draws it (the app draws with the same functions)
_VIEWS = fv.FIGURE_VIEWS

FIGURE_TITLES: dict[str, str] = {
    "fig-rmse": "RMSE vs depth, EM and full physics, sigma cuts (fig:rmse)",
    "fig-ppnn-hist": "PPNN training history (fig:PPNN-hist)",
    "fig-delta": "Deviation distributions with Gaussian fits (fig:delta)",
    "fig-delta-error-a": "Per-track RMSE vs dtheta (fig:delta_error a)",
    "fig-delta-error-b": "Per-track RMSE vs dx (fig:delta_error b)",
    "fig-delta-rmse": "RMSE(PPNN) - RMSE(MLP) outside/inside the 1 sigma cut (fig:delta_RMSE)",
    "fig-examples-a": "Example tracks, 10 quantiles of delta-RMSE < 0 (fig:examples a)",
    "fig-examples-b": "Example tracks, quartiles with the last split (fig:examples b)",
    "fig-second-der": "Second derivative per delta-RMSE quartile (fig:second_der)",
    "fig-230mev": "Water vs slab phantom at 230 MeV (fig:230mev)",
    "sec-times": "Execution time per method (sec:times)",
    "tab-reproduction": "The study's quantitative claims beside ours, under four cut definitions",
    "fig-efficiency": "RMSE vs fraction of protons kept: k-sigma cuts and PPNN+'s learned filter",
    "fig-reliability": "Reliability of PPNN+'s predicted uncertainty",
    "fig-scanner": "Measured inputs: the study's PPNN (ideal data) vs the PPNN trained on the scanner",
    "fig-scanner-3sigma": "The same with 3 sigma cuts on the measured energy and angles",
    "fig-dose": "Dose: RSP noise at matched resolution (MTF10 5 lp/cm) against dose per path and policy",
}


@dataclass
class ReportInputs:
    """What the report is made from; every field may be missing.

    Attributes
    ----------
    evaluations : ``{dataset: Evaluation}``; names used: ``water200_em``,
        ``water200_full`` (fig-rmse, fig-delta; full also for the per-track
        figures), ``water230_full``, ``slab230_full`` (fig-230mev)
    tracks : ``{dataset: TrackSet}`` (true paths for examples / second derivative)
    estimators : ``{dataset: {method: PathEstimator}}`` (example paths)
    histories : ``{model name: history DataFrame}``
    bench : benchmark result dict (sec-times)
    skipped : reasons already known (e.g. a model file missing) ``{figure id: reason}``
    em_dataset, full_dataset, water230_dataset, slab_dataset : data set names
    cut : the cut definition of the evaluations (figures)
    reproduction : ``{dataset: {definition key: CutSummary}}`` (tab-reproduction)
    reproduction_bench : benchmark result for the speed claims of tab-reproduction
        (default: ``bench``)
    efficiency : :class:`ppnn.eval.efficiency.EfficiencyCurves` (fig-efficiency)
    calibrations : ``{dataset: Calibration}`` of PPNN+ (:func:`ppnn.eval.calibration.calibration`;
        fig-reliability)
    dose : an equal-dose results file (``bench/results/dose.json``, :mod:`ppnn.analysis.dose_study`; fig-dose)
    scanner_quality : the JSON of ``scripts/train_scanner_ppnn.py`` (``docs/scanner_quality.json``:
        ``dataset``, ``table`` as columns, ``goals``; fig-scanner)
    """

    evaluations: dict[str, Evaluation] = field(default_factory=dict)
    tracks: dict[str, Any] = field(default_factory=dict)
    estimators: dict[str, dict[str, Any]] = field(default_factory=dict)
    histories: dict[str, pd.DataFrame] = field(default_factory=dict)
    bench: dict | None = None
    skipped: dict[str, str] = field(default_factory=dict)
    em_dataset: str = "water200_em"
    full_dataset: str = "water200_full"
    water230_dataset: str = "water230_full"
    slab_dataset: str = "slab230_full"
    cut: CutDefinition = DEFAULT_CUT
    reproduction: dict[str, dict[str, CutSummary]] = field(default_factory=dict)
    reproduction_bench: dict | None = None
    efficiency: Any = None
    calibrations: dict[str, Any] = field(default_factory=dict)
    scanner_quality: dict | None = None
    dose: dict | None = None


@dataclass
class ReportResult:
    """Figures, key numbers (JSON-able), and the figures skipped with reasons."""

    items: list[FigureExport]
    key_numbers: dict
    skipped: dict[str, str]


#: (figure id, heading, table name) of the tables shown under "Key numbers" in the index
_KEY_TABLES = (("fig-rmse", "Mean RMSE over interior planes per method and cut", "summary"),
               ("fig-delta", "Deviation fits and fractions outside the cuts", "fits"),
               ("fig-delta-rmse", "Delta-RMSE per group", "summary"),
               ("fig-230mev", "Reduction of RMSE by PPNN over MLP", "summary"),
               ("sec-times", "Execution time", ""),
               ("tab-reproduction", "The study's claims beside ours (four cut definitions)", "summary"),
               ("fig-efficiency", "Mean RMSE at a fraction of protons kept", "summary"),
               ("fig-reliability", "Coverage of PPNN+'s predicted intervals, pooled over 10-190 mm", ""),
               ("fig-scanner", "Mean RMSE at 10-190 mm on a scanner's measured inputs", "summary"))


def _records(df: pd.DataFrame) -> list[dict]:
    out = []
    for row in df.to_dict(orient="records"):
        out.append({k: (None if isinstance(v, float) and not math.isfinite(v) else
                        (v.item() if isinstance(v, np.generic) else v)) for k, v in row.items()})
    return out


def _need(inputs: ReportInputs, ds: str, methods: Sequence[str] = ()) -> Evaluation:
    ev = inputs.evaluations.get(ds)
    if ev is None:
        raise PPNNError(f"data set {ds!r} was not evaluated")
    missing = [m for m in methods if m not in ev.methods]
    if missing:
        raise PPNNError(f"data set {ds!r} lacks method(s) {missing} (evaluated: {list(ev.methods)})")
    return ev


@dataclass
class _Build:
    """What the report's figure functions share: the inputs, the options, the results so far."""

    inputs: ReportInputs
    ks: Sequence[float | None]
    seed: int
    direction: str
    items: list[FigureExport] = field(default_factory=list)
    keys: dict[str, Any] = field(default_factory=dict)
    fits: dict[str, Any] = field(default_factory=dict)

    def full(self) -> tuple[Evaluation, dict]:
        """The full-physics evaluation (MLP and PPNN needed) and its projections."""
        ev = _need(self.inputs, self.inputs.full_dataset, ("mlp", "ppnn"))
        return ev, ev.projections(self.direction)

    def fit(self, pr: dict, variable: str) -> Any:
        """The cut's fit of a projection deviation (``dtheta_rad`` or ``dx_mm``), made once."""
        if not self.fits:
            for v in ("dtheta_rad", "dx_mm"):
                self.fits[v] = fit_gaussian(pr[v], sigma=self.inputs.cut.sigma)
        return self.fits[variable]

    def add(self, fid: str, view: fv.FigureView, tables: Mapping[str, pd.DataFrame]) -> None:
        self.items.append(FigureExport(fid, view.figure, dict(tables)))


def _rmse(b: _Build) -> None:
    i = b.inputs
    evs = [i.evaluations[d] for d in (i.em_dataset, i.full_dataset) if d in i.evaluations]
    if not evs:
        raise PPNNError(f"neither {i.em_dataset!r} nor {i.full_dataset!r} was evaluated")
    overlay = (i.em_dataset, "ppnn", None) if (i.em_dataset in i.evaluations and
                                              "ppnn" in i.evaluations[i.em_dataset].methods) else None
    v = _VIEWS["fig-rmse"](evs, b.ks, overlay=overlay, title=FIGURE_TITLES["fig-rmse"])
    b.add("fig-rmse", v, {"": v.table, "summary": v.summary})
    b.keys["rmse_summary"] = _records(v.summary)


def _history(b: _Build) -> None:
    v = _VIEWS["fig-ppnn-hist"](dict(b.inputs.histories), title=FIGURE_TITLES["fig-ppnn-hist"])
    b.add("fig-ppnn-hist", v, {"": v.table})
    b.keys["final_loss"] = _records(v.table.groupby(["model", "split"], sort=False)["loss"].last().reset_index())


def _deviations(b: _Build) -> None:
    i = b.inputs
    names = [d for d in (i.em_dataset, i.full_dataset) if d in i.evaluations]
    if not names:
        raise PPNNError("no EM or full-physics data set was evaluated")
    v = _VIEWS["fig-delta"]([i.evaluations[d] for d in names], direction=b.direction, labels=names, cut_fits=False,
                           line_ks=(1.0, 3.0), title=FIGURE_TITLES["fig-delta"])
    b.add("fig-delta", v, {"": v.table, "fits": v.summary})
    b.keys["deviation_fits"] = _records(v.summary)


def _delta_error(b: _Build) -> None:
    ev, pr = b.full()
    for fid, var, variable in (("fig-delta-error-a", "dtheta_rad", "angle"), ("fig-delta-error-b", "dx_mm", "position")):
        f = b.fit(pr, var)
        v = _VIEWS[fid](ev, variable, ("mlp", "ppnn"), direction=b.direction, fit=f, title=FIGURE_TITLES[fid])
        b.add(fid, v, {"": v.table})
        b.keys.setdefault("fraction_outside_1sigma", {})[var] = f.fraction_outside(pr[var], 1.0)


def _delta_rmse(b: _Build) -> None:
    ev, pr = b.full()
    v = _VIEWS["fig-delta-rmse"](ev, 1.0, direction=b.direction, fit=b.fit(pr, "dtheta_rad"),
                                title=FIGURE_TITLES["fig-delta-rmse"])
    b.add("fig-delta-rmse", v, {"": v.table, "summary": v.summary})
    b.keys["delta_rmse_summary"] = _records(v.summary)


def _tracks(b: _Build) -> Any:
    ts = b.inputs.tracks.get(b.inputs.full_dataset)
    if ts is None:
        raise PPNNError(f"the track set {b.inputs.full_dataset!r} is not loaded (true paths needed)")
    return ts


def _examples(b: _Build) -> None:
    ev, pr = b.full()
    ests = b.inputs.estimators.get(b.inputs.full_dataset)
    if not ests or not all(m in ests for m in ("mlp", "ppnn")):
        raise PPNNError(f"the MLP and PPNN estimators for {b.inputs.full_dataset!r} are not loaded")
    paths = fv.projection_paths(_tracks(b), pr, ests)
    for fid, scheme, labels in (("fig-examples-a", 10, [f"decile {i + 1}" for i in range(10)]),
                                ("fig-examples-b", ex.QUARTILES_SPLIT, ["Q1", "Q2", "Q3", "Q4a", "Q4b"])):
        v = _VIEWS[fid](ev, paths, n_quantiles=scheme, seed=b.seed, direction=b.direction, group_labels=labels,
                       title=FIGURE_TITLES[fid])
        b.add(fid, v, {"": v.table})


def _second_derivative(b: _Build) -> None:
    ev, pr = b.full()
    rows = fv.ProjectionRows(_tracks(b), pr["index"], pr["direction"])  # lazy: read in chunks (bounded memory)
    v = _VIEWS["fig-second-der"](ev, rows, direction=b.direction, title=FIGURE_TITLES["fig-second-der"])
    b.add("fig-second-der", v, {"": v.table, "zmax": v.summary})
    b.keys["second_derivative_scheme"] = sd.SCHEME


def _slab(b: _Build) -> None:
    evs = [_need(b.inputs, d, ("mlp", "ppnn")) for d in (b.inputs.water230_dataset, b.inputs.slab_dataset)]
    v = _VIEWS["fig-230mev"](evs, (None, 3.0), figure_ks=(None,), title=FIGURE_TITLES["fig-230mev"])
    b.add("fig-230mev", v, {"": v.table, **v.summary})
    b.keys["slab_summary"] = _records(v.summary["summary"])


def _timing(b: _Build) -> None:
    v = _VIEWS["sec-times"](b.inputs.bench, title=FIGURE_TITLES["sec-times"])
    b.add("sec-times", v, {"": v.table})
    b.keys["timing"] = _records(v.table)
    if b.inputs.bench is None:
        b.keys["timing_note"] = "no benchmark result given: the study's numbers only"


def _reproduction(b: _Build) -> None:
    i = b.inputs
    bench = i.reproduction_bench if i.reproduction_bench is not None else i.bench
    table = reproduction_table(i.reproduction, bench, datasets={"em": i.em_dataset, "full": i.full_dataset,
                                                                "water230": i.water230_dataset,
                                                                "slab": i.slab_dataset})
    if not len(table):
        raise PPNNError("no claim of the study has its data sets here")
    best, sentence, scores = most_likely_definition(table)
    v = _VIEWS["tab-reproduction"](table, title=FIGURE_TITLES["tab-reproduction"])
    b.add("tab-reproduction", v, {"": v.table, "summary": v.summary})
    b.keys["reproduction"] = {"rows": _records(table), "best_definition": best, "sentence": sentence,
                              "scores": scores}


def _efficiency(b: _Build) -> None:
    v = _VIEWS["fig-efficiency"](b.inputs.efficiency, title=FIGURE_TITLES["fig-efficiency"])
    b.add("fig-efficiency", v, {"": v.table, "summary": v.summary})
    b.keys["efficiency_summary"] = _records(v.summary)


def _reliability(b: _Build) -> None:
    v = _VIEWS["fig-reliability"](b.inputs.calibrations, title=FIGURE_TITLES["fig-reliability"])
    b.add("fig-reliability", v, {"": v.table})
    b.keys["reliability"] = _records(v.table)
    b.keys["one_sigma_coverage"] = {d: c.one_sigma() for d, c in b.inputs.calibrations.items()}


def _scanner(b: _Build) -> None:
    q = b.inputs.scanner_quality
    views = {fid: _VIEWS[fid](q, cut) for fid, cut in fv.SCANNER_CUTS.items()}
    for fid, v in views.items():
        b.add(fid, v, {"": v.table, "summary": v.summary} if fid == "fig-scanner" else {"": v.table})
    b.keys["scanner"] = {"dataset": q.get("dataset"), "summary": _records(views["fig-scanner"].summary),
                         "goals": q.get("goals", {})}


def _dose(b: _Build) -> None:
    v = _VIEWS["dose"](b.inputs.dose, title=FIGURE_TITLES["fig-dose"])
    b.add("fig-dose", v, {"": v.table, "summary": v.summary})
    b.keys["dose_answer"] = v.note
    b.keys["dose_summary"] = _records(v.summary)


#: the report's figures in order: (figure id, the figure ids skipped with it, whether the inputs ask for it,
#: builder); a builder makes its figure id and may make more (fig-delta-error-b, fig-examples-b, fig-scanner-3sigma)
REPORT_FIGURES: tuple[tuple[str, tuple[str, ...], Callable[[ReportInputs], bool], Callable[[_Build], None]], ...] = (
    ("fig-rmse", (), lambda i: True, _rmse),
    ("fig-ppnn-hist", (), lambda i: True, _history),
    ("fig-delta", (), lambda i: True, _deviations),
    ("fig-delta-error-a", ("fig-delta-error-b",), lambda i: True, _delta_error),
    ("fig-delta-rmse", (), lambda i: True, _delta_rmse),
    ("fig-examples-a", ("fig-examples-b",), lambda i: True, _examples),
    ("fig-second-der", (), lambda i: True, _second_derivative),
    ("fig-230mev", (), lambda i: True, _slab),
    ("sec-times", (), lambda i: True, _timing),
    # without summaries, curves, calibrations or a scanner result: not part of this report (the CLI says why)
    ("tab-reproduction", (), lambda i: bool(i.reproduction), _reproduction),
    ("fig-efficiency", (), lambda i: i.efficiency is not None, _efficiency),
    ("fig-reliability", (), lambda i: bool(i.calibrations), _reliability),
    ("fig-scanner", (), lambda i: i.scanner_quality is not None, _scanner),
    ("fig-dose", (), lambda i: i.dose is not None, _dose),
)


def build_report(inputs: ReportInputs, *, ks: Sequence[float | None] = (None, 1.0, 2.0, 3.0), seed: int = 0,
                 direction: str = "both") -> ReportResult:
    """Build every figure whose inputs exist (see module docstring), in the order of :data:`REPORT_FIGURES`.

    A figure whose builder raises :class:`~ppnn.core.errors.PPNNError` is listed in
    ``skipped`` with the message (so are the other figure ids that builder makes).
    """
    b = _Build(inputs, ks, seed, direction, keys={"seed": seed, "ks": [k for k in ks], "direction": direction,
                                                  "cut_definition": inputs.cut.to_json_dict()})
    skipped = dict(inputs.skipped)
    for fid, with_it, wanted, build in REPORT_FIGURES:
        if not wanted(inputs):
            continue
        if fid not in skipped:
            try:
                build(b)
            except PPNNError as exc:
                skipped[fid] = str(exc)
        if fid in skipped:
            for other in with_it:
                skipped.setdefault(other, skipped[fid])
    return ReportResult(items=b.items, key_numbers=b.keys, skipped=skipped)


def _atomic_text(path: Path, text: str) -> None:
    write_text_atomic(path, text)


def _md_table(df: pd.DataFrame, float_fmt: str = "{:.4g}") -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in df.itertuples(index=False):
        cells = [("" if not math.isfinite(v) else float_fmt.format(v)) if isinstance(v, float) else str(v)
                 for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(result: ReportResult, out_dir: str | os.PathLike, *,
                 formats: Sequence[str] | None = None, meta: Mapping | None = None) -> list[Path]:
    """Export figures and tables, then write ``index.md``, ``index.html``, ``key_numbers.json``.

    ``formats=None`` means PNG/SVG/PDF when static export is available here, else
    CSV only (the index says why).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    note = None
    if formats is None:
        note = check_export_available()
        formats = () if note else ("png", "svg", "pdf")
    written = export_all(result.items, out, formats=formats, zip_name="figures.zip" if result.items else None)
    keys = dict(result.key_numbers)
    keys["skipped"] = result.skipped
    keys["meta"] = dict(meta or {})
    if note:
        keys["image_export"] = f"skipped: {note}"
    _atomic_text(out / "key_numbers.json", json.dumps(keys, indent=2, default=str))
    md = ["# PPNN Studio report", ""]
    if meta:
        md += ["## Provenance", ""] + [f"- {k}: {v}" for k, v in meta.items()] + [""]
    if note:
        md += [f"> Images not exported: {note}. Tables (CSV) are written.", ""]
    md += ["## Key numbers", ""]
    tables = {it.figure_id: it.tables for it in result.items}
    sentence = (result.key_numbers.get("reproduction") or {}).get("sentence")
    for fid, label, name in _KEY_TABLES:
        if fid in tables and name in tables[fid]:
            md += [f"### {label}", "", _md_table(tables[fid][name]), ""]
            if fid == "tab-reproduction" and sentence:
                md += [sentence, ""]
    md += ["## Figures", ""]
    for it in result.items:
        md += [f"### {FIGURE_TITLES.get(it.figure_id, it.figure_id)}", ""]
        if "png" in formats:
            md += [f"![{it.figure_id}]({it.figure_id}.png)", ""]
        files = [f"{it.figure_id}.{f}" for f in formats] + [
            (f"{it.figure_id}.csv" if not s else f"{it.figure_id}-{s}.csv") for s in it.tables]
        md += ["Files: " + ", ".join(f"[{f}]({f})" for f in files), ""]
    if result.skipped:
        md += ["## Skipped figures", ""] + [f"- {fid}: {why}" for fid, why in result.skipped.items()] + [""]
    _atomic_text(out / "index.md", "\n".join(md) + "\n")
    # HTML: same content
    h = ["<!doctype html><html><head><meta charset='utf-8'><title>PPNN Studio report</title>",
         "<style>body{font-family:sans-serif;max-width:1300px;margin:auto}table{border-collapse:collapse}"
         "td,th{border:1px solid #ccc;padding:2px 6px;font-size:12px}img{max-width:100%}</style></head><body>",
         "<h1>PPNN Studio report</h1>"]
    if meta:
        h.append("<h2>Provenance</h2><ul>" + "".join(f"<li>{html.escape(str(k))}: {html.escape(str(v))}</li>"
                                                    for k, v in meta.items()) + "</ul>")
    if note:
        h.append(f"<p><b>Images not exported:</b> {html.escape(note)}</p>")
    h.append("<h2>Key numbers</h2>")
    for fid, label, name in _KEY_TABLES:
        if fid in tables and name in tables[fid]:
            h.append(f"<h3>{html.escape(label)}</h3>" + tables[fid][name].to_html(index=False, float_format="%.4g"))
            if fid == "tab-reproduction" and sentence:
                h.append(f"<p>{html.escape(sentence)}</p>")
    h.append("<h2>Figures</h2>")
    for it in result.items:
        h.append(f"<h3>{html.escape(FIGURE_TITLES.get(it.figure_id, it.figure_id))}</h3>")
        if "png" in formats:
            h.append(f"<img src='{it.figure_id}.png' alt='{it.figure_id}'>")
        files = [f"{it.figure_id}.{f}" for f in formats] + [
            (f"{it.figure_id}.csv" if not s else f"{it.figure_id}-{s}.csv") for s in it.tables]
        h.append("<p>" + " ".join(f"<a href='{f}'>{f}</a>" for f in files) + "</p>")
    if result.skipped:
        h.append("<h2>Skipped figures</h2><ul>" + "".join(
            f"<li>{html.escape(fid)}: {html.escape(why)}</li>" for fid, why in result.skipped.items()) + "</ul>")
    h.append("</body></html>")
    _atomic_text(out / "index.html", "\n".join(h))
    return written + [out / "index.md", out / "index.html", out / "key_numbers.json"]
