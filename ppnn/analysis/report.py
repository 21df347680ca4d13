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
The sigma cuts of the figures follow ``ReportInputs.cut`` (a
:class:`~ppnn.eval.cuts.CutDefinition`: the evaluations are built with it, and the
dtheta / dx sigma lines of the per-track figures use its sigma).
"""

from __future__ import annotations

import html
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ppnn.analysis import (
    delta_rmse as dr,
    calibration_figures as cf,
    filter_figures as ef,
    reproduction_table as rp,
    scanner_figures as scn,
    deviations as dv,
    error_vs_deviation as evd,
    examples as ex,
    rmse as rm,
    second_derivative as sd,
    slab as sl,
    timing as tm,
)
from ppnn.eval.cuts import DEFAULT_CUT, CutDefinition
from ppnn.eval.evaluation import Evaluation
from ppnn.eval.reproduction import CutSummary, most_likely_definition, reproduction_table
from ppnn.eval.rmse_tables import rmse_summary
from ppnn.analysis.export import FigureExport, check_export_available, export_all
from ppnn.core.errors import PPNNError
from ppnn.core.gaussian import fit_gaussian
from ppnn.io.atomic import write_text_atomic

__all__ = ["ReportInputs", "ReportResult", "build_report", "write_report", "FIGURE_TITLES"]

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


def build_report(inputs: ReportInputs, *, ks: Sequence[float | None] = (None, 1.0, 2.0, 3.0), seed: int = 0,
                 direction: str = "both") -> ReportResult:
    """Build every figure whose inputs exist (see module docstring)."""
    items: list[FigureExport] = []
    keys: dict[str, Any] = {"seed": seed, "ks": [k for k in ks], "direction": direction,
                            "cut_definition": inputs.cut.to_json_dict()}
    skipped = dict(inputs.skipped)

    def attempt(fid: str, fn) -> None:
        if fid in skipped:
            return
        try:
            fn()
        except PPNNError as exc:
            skipped[fid] = str(exc)

    # 1. RMSE vs depth
    def f_rmse():
        evs = [inputs.evaluations[d] for d in (inputs.em_dataset, inputs.full_dataset) if d in inputs.evaluations]
        if not evs:
            raise PPNNError(f"neither {inputs.em_dataset!r} nor {inputs.full_dataset!r} was evaluated")
        df = pd.concat([e.rmse_vs_depth(ks) for e in evs], ignore_index=True)
        summ = rmse_summary(df)
        overlay = (inputs.em_dataset, "ppnn", None) if (inputs.em_dataset in inputs.evaluations and
                                                        "ppnn" in inputs.evaluations[inputs.em_dataset].methods) else None
        fig = rm.rmse_vs_depth_figure(df, overlay=overlay, title=FIGURE_TITLES["fig-rmse"])
        items.append(FigureExport("fig-rmse", fig, {"": df, "summary": summ}))
        keys["rmse_summary"] = _records(summ)

    attempt("fig-rmse", f_rmse)

    # 2. training history
    def f_hist():
        if not inputs.histories:
            raise PPNNError("no model with a training history was found")
        frames = []
        for name, h in inputs.histories.items():
            h = h.copy()
            h.insert(0, "model", name)
            frames.append(h)
        df = pd.concat(frames, ignore_index=True)
        import plotly.graph_objects as go

        fig = go.Figure()
        for (model, split), g in df.groupby(["model", "split"], sort=False):
            fig.add_trace(go.Scatter(x=g["epoch"].to_numpy(), y=g["loss"].to_numpy(), mode="lines",
                                     name=f"{model} {split}", line=dict(dash="solid" if split == "train" else "dash")))
        fig.update_yaxes(type="log", title_text="loss (MSE)")
        fig.update_xaxes(title_text="epoch")
        from ppnn.analysis.style import apply_layout

        apply_layout(fig, title=FIGURE_TITLES["fig-ppnn-hist"])
        items.append(FigureExport("fig-ppnn-hist", fig, {"": df}))
        last = df.groupby(["model", "split"], sort=False)["loss"].last().reset_index()
        keys["final_loss"] = _records(last)

    attempt("fig-ppnn-hist", f_hist)

    # 3. deviation distributions
    def f_delta():
        samples = {}
        for d in (inputs.em_dataset, inputs.full_dataset):
            if d in inputs.evaluations:
                pr = inputs.evaluations[d].projections(direction)
                samples[d] = {"dtheta_rad": pr["dtheta_rad"], "dx_mm": pr["dx_mm"]}
        if not samples:
            raise PPNNError("no EM or full-physics data set was evaluated")
        hist, summ = dv.deviation_tables(samples)
        fig = dv.deviation_figure(hist, summ, title=FIGURE_TITLES["fig-delta"])
        items.append(FigureExport("fig-delta", fig, {"": hist, "fits": summ}))
        keys["deviation_fits"] = _records(summ)
        return summ

    attempt("fig-delta", f_delta)

    # 4-7: per-track figures on the full-physics data set
    def per_track():
        ev = _need(inputs, inputs.full_dataset, ("mlp", "ppnn"))
        pr = ev.projections(direction)
        return ev, pr

    fit_cache: dict[str, Any] = {}

    def fits_of(pr) -> dict:
        if not fit_cache:
            fit_cache["dtheta_rad"] = fit_gaussian(pr["dtheta_rad"], sigma=inputs.cut.sigma)
            fit_cache["dx_mm"] = fit_gaussian(pr["dx_mm"], sigma=inputs.cut.sigma)
        return fit_cache

    def f_delta_error():
        ev, pr = per_track()
        fits = fits_of(pr)
        rm_ = {m: pr["rmse"][m] for m in ("mlp", "ppnn")}
        for fid, var in (("fig-delta-error-a", "dtheta_rad"), ("fig-delta-error-b", "dx_mm")):
            f = fits[var]
            df = evd.error_vs_deviation_table(pr[var], rm_, variable=var, mu=f.mu, sigma=f.sigma)
            fig = evd.error_vs_deviation_figure(df, title=FIGURE_TITLES[fid])
            items.append(FigureExport(fid, fig, {"": df}))
            keys.setdefault("fraction_outside_1sigma", {})[var] = f.fraction_outside(pr[var], 1.0)

    attempt("fig-delta-error-a", f_delta_error)
    if "fig-delta-error-a" in skipped:
        skipped.setdefault("fig-delta-error-b", skipped["fig-delta-error-a"])

    delta_cache: dict[str, np.ndarray] = {}

    def f_delta_rmse():
        ev, pr = per_track()
        f = fits_of(pr)["dtheta_rad"]
        delta = dr.delta_rmse(pr["rmse"]["ppnn"], pr["rmse"]["mlp"])
        delta_cache["delta"] = delta
        hist, summ = dr.delta_rmse_tables(delta, pr["dtheta_rad"], mu=f.mu, sigma=f.sigma, k=1.0)
        fig = dr.delta_rmse_figure(hist, title=FIGURE_TITLES["fig-delta-rmse"])
        items.append(FigureExport("fig-delta-rmse", fig, {"": hist, "summary": summ}))
        keys["delta_rmse_summary"] = _records(summ)

    attempt("fig-delta-rmse", f_delta_rmse)

    def true_paths(pr, idx: np.ndarray | None = None) -> "_ProjectionRows | np.ndarray":
        ts = inputs.tracks.get(inputs.full_dataset)
        if ts is None:
            raise PPNNError(f"the track set {inputs.full_dataset!r} is not loaded (true paths needed)")
        rows = _ProjectionRows(ts, pr["index"], pr["direction"])
        return rows if idx is None else rows[idx]

    def f_examples():
        ev, pr = per_track()
        ests = inputs.estimators.get(inputs.full_dataset)
        if not ests or not all(m in ests for m in ("mlp", "ppnn")):
            raise PPNNError(f"the MLP and PPNN estimators for {inputs.full_dataset!r} are not loaded")
        ts = inputs.tracks.get(inputs.full_dataset)
        if ts is None:
            raise PPNNError(f"the track set {inputs.full_dataset!r} is not loaded (true paths needed)")
        delta = delta_cache.get("delta")
        if delta is None:
            delta = dr.delta_rmse(pr["rmse"]["ppnn"], pr["rmse"]["mlp"])
        for fid, scheme in (("fig-examples-a", 10), ("fig-examples-b", ex.QUARTILES_SPLIT)):
            idx = ex.pick_tracks_by_quantile(delta, scheme, seed=seed)
            truth = true_paths(pr, idx)
            tid, dirn = pr["index"][idx], pr["direction"][idx]
            th_in = np.where(dirn == 0, np.asarray(ts.theta_in_rad)[tid], np.asarray(ts.phi_in_rad)[tid])
            th_out = np.where(dirn == 0, np.asarray(ts.theta_out_rad)[tid], np.asarray(ts.phi_out_rad)[tid])
            paths = {m: np.asarray(ests[m].predict(truth[:, 0], th_in, truth[:, -1], th_out), dtype=np.float64)
                     for m in ("mlp", "ppnn")}
            labels = ([f"decile {i + 1}" for i in range(10)] if scheme == 10 else
                      ["Q1", "Q2", "Q3", "Q4a", "Q4b"])
            df = ex.examples_table(ev.z_mm, idx, truth, paths, delta_rmse=delta[idx], group_labels=labels)
            # rows: methods (true, mlp, ppnn) x groups x planes
            df["direction"] = np.tile(np.repeat(np.where(dirn == 0, "x", "y"), ev.z_mm.size), 3)
            fig = ex.examples_figure(df, title=FIGURE_TITLES[fid])
            items.append(FigureExport(fid, fig, {"": df}))

    attempt("fig-examples-a", f_examples)
    if "fig-examples-a" in skipped:
        skipped.setdefault("fig-examples-b", skipped["fig-examples-a"])

    def f_second():
        ev, pr = per_track()
        delta = delta_cache.get("delta")
        if delta is None:
            delta = dr.delta_rmse(pr["rmse"]["ppnn"], pr["rmse"]["mlp"])
        groups = ex.quantile_groups(delta, 4)
        if not np.any(groups >= 0):
            raise PPNNError("no track has delta-RMSE < 0")
        truth = true_paths(pr)  # lazy: rows fetched in chunks (bounded memory)
        d2, zmax = sd.second_derivative_tables(ev.z_mm, truth, groups, group_labels=["Q1", "Q2", "Q3", "Q4"])
        fig = sd.second_derivative_figure(d2, zmax, title=FIGURE_TITLES["fig-second-der"])
        items.append(FigureExport("fig-second-der", fig, {"": d2, "zmax": zmax}))
        keys["second_derivative_scheme"] = sd.SCHEME

    attempt("fig-second-der", f_second)

    # 8. slab
    def f_slab():
        w = _need(inputs, inputs.water230_dataset, ("mlp", "ppnn"))
        s = _need(inputs, inputs.slab_dataset, ("mlp", "ppnn"))
        cuts = (None, 3.0)
        df = pd.concat([w.rmse_vs_depth(cuts, ("mlp", "ppnn")), s.rmse_vs_depth(cuts, ("mlp", "ppnn"))],
                       ignore_index=True)
        reps = {**w.rmse_replicates(cuts, ("mlp", "ppnn")), **s.rmse_replicates(cuts, ("mlp", "ppnn"))}
        red = sl.slab_reduction_table(df, replicates=reps)
        summ = sl.slab_summary(red)
        fig = sl.slab_figure(df[df["cut"] == "no cut"], red, title=FIGURE_TITLES["fig-230mev"])
        items.append(FigureExport("fig-230mev", fig, {"": df, "reduction": red, "summary": summ}))
        keys["slab_summary"] = _records(summ)

    attempt("fig-230mev", f_slab)

    # 9. timing
    def f_time():
        df = tm.timing_table(inputs.bench)
        fig = tm.timing_figure(df, title=FIGURE_TITLES["sec-times"])
        items.append(FigureExport("sec-times", fig, {"": df}))
        keys["timing"] = _records(df)
        if inputs.bench is None:
            keys["timing_note"] = "no benchmark result given: the study's numbers only"

    attempt("sec-times", f_time)

    # 10. the study's claims beside ours, four cut definitions
    def f_repro():
        bench = inputs.reproduction_bench if inputs.reproduction_bench is not None else inputs.bench
        table = reproduction_table(inputs.reproduction, bench,
                                   datasets={"em": inputs.em_dataset, "full": inputs.full_dataset,
                                             "water230": inputs.water230_dataset, "slab": inputs.slab_dataset})
        if not len(table):
            raise PPNNError("no claim of the study has its data sets here")
        best, sentence, scores = most_likely_definition(table)
        fig = rp.reproduction_figure(table, title=FIGURE_TITLES["tab-reproduction"])
        items.append(FigureExport("tab-reproduction", fig, {"": table, "summary": rp.reproduction_wide_table(table)}))
        keys["reproduction"] = {"rows": _records(table), "best_definition": best, "sentence": sentence,
                                "scores": scores}

    if inputs.reproduction:  # without summaries: not part of this report (the CLI says why in skipped)
        attempt("tab-reproduction", f_repro)

    # 11. PPNN+: efficiency curves and the reliability diagram
    def f_efficiency():
        if inputs.efficiency is None:
            raise PPNNError("no efficiency curves were computed (needs the MLP, PPNN or PPNN+ on the full set)")
        table = inputs.efficiency.table
        summ = ef.efficiency_summary(table)
        fig = ef.efficiency_figure(table, title=FIGURE_TITLES["fig-efficiency"])
        items.append(FigureExport("fig-efficiency", fig, {"": table, "summary": summ}))
        keys["efficiency_summary"] = _records(summ)

    if inputs.efficiency is not None:  # without curves: not part of this report (the CLI says why in skipped)
        attempt("fig-efficiency", f_efficiency)

    def f_reliability():
        if not inputs.calibrations:
            raise PPNNError("PPNN+ was not evaluated (no PPNN+ model for the data sets)")
        rel = pd.concat([c.reliability() for c in inputs.calibrations.values()], ignore_index=True)
        fig = cf.reliability_figure(rel, title=FIGURE_TITLES["fig-reliability"])
        items.append(FigureExport("fig-reliability", fig, {"": rel}))
        keys["reliability"] = _records(rel)
        keys["one_sigma_coverage"] = {d: c.one_sigma() for d, c in inputs.calibrations.items()}

    if inputs.calibrations:
        attempt("fig-reliability", f_reliability)

    # 12. a real scanner: trained on ideal data vs on the scanner, measured inputs
    def f_scanner():
        q = inputs.scanner_quality
        table = pd.DataFrame(q["table"])
        figs = [scn.degradation_figure(table, cut=c, title=f"{q.get('dataset', '')}: {c}")
                for c in ("no cut", "3 sigma")]
        inner = table[(table["z_mm"] >= 10.0) & (table["z_mm"] <= 190.0)]
        summ = (inner.groupby(["method", "cut"], sort=False)
                .agg(mean_rmse_mm=("rmse_mm", "mean"), fraction_kept=("fraction_kept", "first")).reset_index())
        for fig, suffix in zip(figs, ("", "-3sigma")):
            items.append(FigureExport(f"fig-scanner{suffix}", fig, {"": table, "summary": summ} if not suffix else
                                      {"": table}))
        keys["scanner"] = {"dataset": q.get("dataset"), "summary": _records(summ), "goals": q.get("goals", {})}

    if inputs.scanner_quality is not None:
        attempt("fig-scanner", f_scanner)
    return ReportResult(items=items, key_numbers=keys, skipped=skipped)


class _ProjectionRows:
    """Row access to true paths of projections (x rows for direction 0, y for 1).

    ``rows[sel]`` returns a float32 ``(len(sel), P)`` array; nothing is copied
    until asked, so callers can stream over many projections in chunks.
    """

    def __init__(self, ts: Any, index: np.ndarray, direction: np.ndarray) -> None:
        self.ts, self.index, self.direction = ts, np.asarray(index), np.asarray(direction)

    def __len__(self) -> int:
        return int(self.index.size)

    def __getitem__(self, sel) -> np.ndarray:
        tid = np.atleast_1d(self.index[sel])
        dirn = np.atleast_1d(self.direction[sel])
        out = np.empty((tid.size, np.asarray(self.ts.z_mm).size), dtype=np.float32)
        for d, arr in ((0, self.ts.x_mm), (1, self.ts.y_mm)):
            m = dirn == d
            if m.any():
                out[m] = np.asarray(arr[tid[m]], dtype=np.float32)
        return out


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
