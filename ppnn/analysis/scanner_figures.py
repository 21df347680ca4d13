"""Figures of a real scanner: RMSE vs depth on measured data, sweeps of the tracker and the beam.

Every path estimator here is fed what the scanner measured (the tracker lines
extrapolated to the faces, the detector's energy; :func:`ppnn.reco.measured.measured_inputs`)
and compared with the true path at every plane.  RMSE at plane p pools x and y as the
study does, ``sqrt(sum_i w_i [(dx_i)^2 + (dy_i)^2] / (2 sum_i w_i))``; the 95 % band is
a seeded Poisson bootstrap over tracks (each replicate weights track i by Poisson(1)).
A sigma cut uses the *measured* exit energy and angle differences (what a scanner can
cut on), fitted as :class:`ppnn.eval.cuts.SigmaCut`.

Pure functions: a tidy :class:`pandas.DataFrame` and a plotly figure builder each.

* :func:`measured_rmse_table` - RMSE vs depth per method on one measured track set
  (the columns of :func:`ppnn.analysis.rmse.rmse_vs_depth_figure`, which plots it);
* :func:`tracker_sweep_table` - simulate a scanner with one parameter swept
  (``sigma_p_mm`` of every plane, or ``x_over_X0`` of every plane) and tabulate each
  method's RMSE (mean over depth, at the faces, in the middle); :func:`sweep_figure`;
* :func:`divergence_sweep_table` - the same for the beam's angular spread;
* :func:`comparison_table` - :func:`measured_rmse_table` of the registry methods and of
  several PPNN models at once (e.g. the PPNN trained on the scanner and the study's PPNN
  trained on ideal data), each model under its own method name;
* :func:`degradation_figure` - the study's PPNN on measured inputs next to the PPNN trained
  on the scanner and the tracker-aware MLP: RMSE vs depth and the ratio to the MLP.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis import style
from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import SigmaCut, cut_deviations, cut_label
from ppnn.reco.measured import entry_energy_of, measured_inputs, scanner_of
from ppnn.reco.mlp_coefficients import coefficients_for
from ppnn.reco.registry import ESTIMATORS, make_estimator
from ppnn.reco.scanner_methods import predict_measured
from ppnn.sim.phantom import water_phantom
from ppnn.sim.scanner import BeamShape, Scanner, load_scanner
from ppnn.sim.transport import SimulationConfig, simulate

__all__ = [
    "SCANNER_METHODS",
    "measured_rmse_table",
    "bootstrap_rmse",
    "tracker_sweep_table",
    "divergence_sweep_table",
    "sweep_figure",
    "scanner_variant",
    "SCANNER_METHOD_LABELS",
    "SCANNER_METHOD_COLORS",
    "comparison_table",
    "degradation_figure",
]

#: the default methods compared on measured data
SCANNER_METHODS: tuple[str, ...] = ("slp-meas", "mlp-meas", "mlp-tracker", "mlp-energy", "csp-opt")
#: display labels of the methods on measured data, with the two PPNN models of the comparison
#: (``ppnn-measured``: trained on the scanner's measurement; ``ppnn-study``: trained on ideal data)
SCANNER_METHOD_LABELS: dict[str, str] = {
    "slp-meas": "SLP (measured)", "mlp-meas": "MLP (measured)", "mlp-tracker": "MLP with tracker errors",
    "mlp-energy": "energy-adaptive MLP", "csp-opt": "CSP (optimised Lambda)",
    "ppnn-measured": "PPNN trained on the scanner", "ppnn-study": "PPNN trained on ideal data",
    "ppnn-plus-measured": "PPNN+ trained on the scanner",
}
#: one distinct colour per method on measured data (the figures of this module and the Scanner page)
SCANNER_METHOD_COLORS: dict[str, str] = {
    "slp-meas": "#7f7f7f", "mlp-meas": "#17becf", "mlp-tracker": "#1f77b4", "mlp-energy": "#2ca02c",
    "csp-opt": "#8c564b", "ppnn-measured": "#d62728", "ppnn-study": "#ff7f0e", "ppnn-plus-measured": "#9467bd",
}


def _color(method: str) -> str:
    return SCANNER_METHOD_COLORS.get(method, style.method_color(method))


def bootstrap_rmse(se: np.ndarray, *, n_boot: int = 64, seed: int = 0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RMSE per depth and its 95 % Poisson-bootstrap interval.

    Parameters
    ----------
    se : (N, P) float
        Per-track squared error pooled over x and y, ``(dx^2 + dy^2) / 2``, mm^2.
    n_boot : int >= 0
        Replicates (0: no interval, NaN bounds).
    seed : int
        Seed of the replicate weights.

    Returns
    -------
    rmse, lo, hi : (P,) float64, mm
    """
    se = np.asarray(se, dtype=np.float64)
    rmse = np.sqrt(se.mean(axis=0))
    if n_boot <= 0 or se.shape[0] == 0:
        nan = np.full(se.shape[1], np.nan)
        return rmse, nan, nan
    w = np.random.default_rng(seed).poisson(1.0, size=(n_boot, se.shape[0])).astype(np.float64)
    reps = np.sqrt((w @ se) / np.maximum(w.sum(axis=1, keepdims=True), 1.0))
    lo, hi = np.percentile(reps, [2.5, 97.5], axis=0)
    return rmse, lo, hi


def _estimator(method: str, ts: Any, e_in: float, e_out: float, model: Any) -> Any:
    opts: dict[str, Any] = {}
    sc = scanner_of(ts.meta)
    if method == "mlp-tracker":
        opts = {"scanner": sc if sc is not None else Scanner(), "energy_in_MeV": e_in, "energy_out_MeV": e_out}
    elif method == "mlp-energy":
        opts = {"energy_in_MeV": e_in}
    coeffs = None
    if ESTIMATORS[method].uses_mlp_coefficients:  # the project's calibration policy
        coeffs, _ = coefficients_for(ts.meta.energy_MeV, phantom=ts.meta.phantom, z_mm=ts.z_mm,
                                     mean_inv_beta2p2_MeV2=ts.mean_inv_beta2p2_MeV2)
    return make_estimator(method, ts.z_mm, energy_MeV=ts.meta.energy_MeV, model=model, mlp_coefficients=coeffs,
                          **opts)


def measured_rmse_table(ts: Any, methods: Sequence[str] = SCANNER_METHODS, *, ks: Sequence[float | None] = (None,),
                        dataset: str = "", model: Any = None, n_boot: int = 64, seed: int = 0) -> pd.DataFrame:
    """RMSE vs depth of each method on the measured inputs of ``ts``, against its true path.

    Parameters
    ----------
    ts : TrackSet
        With measured fields (a non-ideal scanner) or without (the true face values are used).
    methods : registry method names; ``ppnn*`` need ``model``.
    ks : sigma cuts (None: all tracks) on the measured exit energy and angle differences.
    dataset : label of the ``dataset`` column.

    Returns
    -------
    DataFrame
        Columns ``dataset, method, cut, k, fraction_kept, n_tracks, z_mm, rmse_mm, ci_lo_mm, ci_hi_mm``
        (one row per method, cut and plane).
    """
    if not getattr(ts, "has_interior_truth", True):
        raise PPNNError("measured RMSE: the track set has no true interior path")
    e_in = entry_energy_of(ts.meta)
    f = measured_inputs(ts, energy_in_MeV=e_in)
    e_out = float(np.mean(f["energy_out_MeV"]))
    devs = cut_deviations(f)
    cut = SigmaCut.fit(devs) if any(k is not None for k in ks) else None
    rows = []
    for method in methods:
        est = _estimator(method, ts, e_in, e_out, model)
        if hasattr(est, "predict_xy"):  # PPNN+: both projections and the exit energy at once
            px, py = est.predict_xy(f)
        else:
            px, py = predict_measured(est, ts, energy_in_MeV=e_in)
        se = 0.5 * ((np.asarray(px, np.float64) - ts.x_mm) ** 2 + (np.asarray(py, np.float64) - ts.y_mm) ** 2)
        for k in ks:
            keep = np.ones(ts.n_tracks, bool) if k is None else cut.mask(k, devs)
            rmse, lo, hi = bootstrap_rmse(se[keep], n_boot=n_boot, seed=seed)
            rows.append(pd.DataFrame({
                "dataset": dataset, "method": method, "cut": cut_label(k), "k": np.nan if k is None else float(k),
                "fraction_kept": float(keep.mean()), "n_tracks": int(keep.sum()), "z_mm": ts.z_mm,
                "rmse_mm": rmse, "ci_lo_mm": lo, "ci_hi_mm": hi,
            }))  # fmt: skip
    return pd.concat(rows, ignore_index=True)


def scanner_variant(base: Scanner, *, sigma_p_mm: float | None = None, x_over_X0: float | None = None,
                    beam: BeamShape | None | str = "keep") -> Scanner:
    """``base`` with every plane's sigma_p and/or x/X0 (of its material) replaced, or another beam."""
    def plane(p):
        kw = {}
        if sigma_p_mm is not None:
            kw["sigma_p_mm"] = float(sigma_p_mm)
        if x_over_X0 is not None:
            kw["thickness_mm"], kw["x_over_X0"] = 0.0, float(x_over_X0)
        return dataclasses.replace(p, **kw)

    kw: dict[str, Any] = {"upstream": tuple(plane(p) for p in base.upstream),
                          "downstream": tuple(plane(p) for p in base.downstream)}
    if beam != "keep":
        kw["beam"] = beam
    return dataclasses.replace(base, **kw)


def _summary_rows(ts: Any, methods: Sequence[str], n_boot: int, seed: int, extra: dict,
                  k: float | None = None) -> list[dict]:
    table = measured_rmse_table(ts, methods, ks=(k,), n_boot=n_boot, seed=seed)
    z = ts.z_mm
    mid = int(np.argmin(np.abs(z - 0.5 * z[-1])))
    rows = []
    for method, g in table.groupby("method", sort=False):
        r = g["rmse_mm"].to_numpy()
        rows.append({**extra, "method": method, "cut": cut_label(k), "n_tracks": int(g["n_tracks"].iloc[0]),
                     "mean_rmse_mm": float(r.mean()), "entry_rmse_mm": float(r[0]),
                     "mid_rmse_mm": float(r[mid]), "exit_rmse_mm": float(r[-1]),
                     "max_rmse_mm": float(r.max())})
    return rows


def _run(scanner: Scanner, *, n_protons: int, energy_MeV: float, thickness_mm: float, physics: str, seed: int) -> Any:
    cfg = SimulationConfig(phantom=water_phantom(thickness_mm), energy_MeV=energy_MeV, physics=physics,
                           n_protons=n_protons, seed=seed, scanner=scanner)  # fmt: skip
    return simulate(cfg)


def tracker_sweep_table(parameter: str = "sigma_p_mm", values: Sequence[float] = (0.0, 0.05, 0.1, 0.2, 0.3), *,
                        base: Scanner | str = "silicon-strip", methods: Sequence[str] = SCANNER_METHODS,
                        n_protons: int = 20_000, energy_MeV: float = 200.0, thickness_mm: float = 200.0,
                        physics: str = "full", seed: int = 1, n_boot: int = 0, k: float | None = None,
                        progress: Callable[[int, int], None] | None = None) -> pd.DataFrame:
    """Simulate ``base`` with ``parameter`` of every plane set to each of ``values``; RMSE per method.

    Parameters
    ----------
    parameter : ``"sigma_p_mm"`` (mm, 0 to 0.3) or ``"x_over_X0"`` (0 to 0.01 per plane).
    base : the scanner (or a shipped name) whose planes are varied; the other parameter keeps its value.
    n_protons, energy_MeV, thickness_mm, physics, seed : the simulation of each point (water
        phantom; the same seed for every point, so the points share their phantom stream).
    k : sigma cut on the measured quantities (None: all tracks).

    Returns
    -------
    DataFrame
        ``parameter, value, method, cut, n_tracks, mean_rmse_mm, entry_rmse_mm, mid_rmse_mm, exit_rmse_mm, max_rmse_mm``.
    """
    if parameter not in ("sigma_p_mm", "x_over_X0"):
        raise PPNNError(f"sweep parameter: expected 'sigma_p_mm' or 'x_over_X0', got {parameter!r}")
    sc0 = load_scanner(base)
    if not sc0.has_planes:
        raise PPNNError(f"sweep: the base scanner {sc0.name!r} has no tracker planes to vary")
    rows: list[dict] = []
    for i, v in enumerate(values):
        sc = scanner_variant(sc0, **{parameter: float(v)})
        ts = _run(sc, n_protons=n_protons, energy_MeV=energy_MeV, thickness_mm=thickness_mm, physics=physics, seed=seed)
        rows += _summary_rows(ts, methods, n_boot, seed, {"parameter": parameter, "value": float(v)}, k)
        if progress is not None:
            progress(i + 1, len(values))
    return pd.DataFrame(rows)


def divergence_sweep_table(values_rad: Sequence[float] = (0.0, 0.002, 0.005, 0.01), *,
                           base: Scanner | str = "silicon-strip", methods: Sequence[str] = SCANNER_METHODS,
                           n_protons: int = 20_000, energy_MeV: float = 200.0, thickness_mm: float = 200.0,
                           physics: str = "full", seed: int = 1, n_boot: int = 0, k: float | None = None,
                           progress: Callable[[int, int], None] | None = None) -> pd.DataFrame:
    """The effect of the beam's angular spread: a pencil beam of each divergence sigma (rad) through ``base``.

    Same columns as :func:`tracker_sweep_table` with ``parameter = "divergence_sigma_rad"``.
    """
    sc0 = load_scanner(base)
    rows: list[dict] = []
    for i, v in enumerate(values_rad):
        sc = scanner_variant(sc0, beam=BeamShape(kind="pencil", divergence_sigma_rad=float(v)))
        ts = _run(sc, n_protons=n_protons, energy_MeV=energy_MeV, thickness_mm=thickness_mm, physics=physics, seed=seed)
        rows += _summary_rows(ts, methods, n_boot, seed, {"parameter": "divergence_sigma_rad", "value": float(v)}, k)
        if progress is not None:
            progress(i + 1, len(values_rad))
    return pd.DataFrame(rows)


_AXIS = {"sigma_p_mm": "tracker resolution sigma_p (mm)", "x_over_X0": "material per plane x/X0",
         "divergence_sigma_rad": "beam divergence sigma (rad)"}


def sweep_figure(df: pd.DataFrame, *, metric: str = "mean_rmse_mm", title: str | None = None) -> go.Figure:
    """One line per method: ``metric`` (mean/entry/mid/exit/max RMSE, mm) against the swept value."""
    if df.empty:
        raise PPNNError("sweep figure: the table is empty")
    parameter = str(df["parameter"].iloc[0])
    fig = go.Figure()
    for method, g in df.groupby("method", sort=False):
        fig.add_trace(go.Scatter(x=g["value"].to_numpy(), y=g[metric].to_numpy(), mode="lines+markers",
                                 name=SCANNER_METHOD_LABELS.get(method, style.method_label(method)),
                                 line=dict(color=_color(method), width=2)))
    fig.update_xaxes(title_text=_AXIS.get(parameter, parameter))
    fig.update_yaxes(title_text=metric.replace("_mm", " (mm)").replace("_", " "))
    style.apply_layout(fig, title=title or f"{metric.replace('_mm', '').replace('_', ' ')} vs {_AXIS.get(parameter, parameter)}")
    return fig


def comparison_table(ts: Any, methods: Sequence[str] = SCANNER_METHODS, *, models: Mapping[str, Any] | None = None,
                     ks: Sequence[float | None] = (None,), dataset: str = "", n_boot: int = 64,
                     seed: int = 0) -> pd.DataFrame:
    """:func:`measured_rmse_table` of ``methods`` plus one PPNN per entry of ``models``.

    Parameters
    ----------
    ts : TrackSet with the true path (measured fields of a scanner, or none: true face values).
    methods : registry methods without a model (``ppnn*`` belong in ``models``).
    models : method name -> (model directory or LoadedModel, registry method), e.g.
        ``{"ppnn-measured": (dir_a, "ppnn"), "ppnn-study": (dir_b, "ppnn")}``; a bare model
        stands for ``(model, "ppnn")``.  Each model's rows carry its key in ``method``.
    ks, dataset, n_boot, seed : as :func:`measured_rmse_table` (the same seed: the bootstrap
        replicates of all methods weight the same tracks, so their CIs are paired).

    Returns
    -------
    DataFrame with the columns of :func:`measured_rmse_table`.
    """
    parts = []
    if methods:
        parts.append(measured_rmse_table(ts, methods, ks=ks, dataset=dataset, n_boot=n_boot, seed=seed))
    for name, spec in (models or {}).items():
        model, method = spec if isinstance(spec, tuple) else (spec, "ppnn")
        t = measured_rmse_table(ts, (method,), ks=ks, dataset=dataset, model=model, n_boot=n_boot, seed=seed)
        t["method"] = name
        parts.append(t)
    if not parts:
        raise PPNNError("comparison table: no method and no model")
    return pd.concat(parts, ignore_index=True)


def degradation_figure(table: pd.DataFrame, *, cut: str = "no cut", reference: str = "mlp-tracker",
                       methods: Sequence[str] = ("ppnn-study", "ppnn-measured", "mlp-tracker"),
                       title: str | None = None) -> go.Figure:
    """The study's PPNN on measured inputs vs the PPNN trained on the scanner vs the tracker-aware MLP.

    Parameters
    ----------
    table : a :func:`comparison_table` (columns ``method, cut, z_mm, rmse_mm, ci_lo_mm, ci_hi_mm``)
        holding ``methods`` for ``cut``.
    cut : the ``cut`` label to show (``"no cut"``, ``"3 sigma"``).
    reference : the method of the lower panel's denominator.
    methods : the curves, in drawing order (those missing from the table are left out).

    Returns
    -------
    plotly Figure: top, RMSE (mm) vs depth (mm) with the 95 % bootstrap bands; bottom, each
    curve's RMSE divided by the reference's RMSE (each band divided by it as well).
    """
    sub = table[table["cut"] == cut]
    ref = sub[sub["method"] == reference]
    if ref.empty:
        raise PPNNError(f"degradation figure: no {reference!r} rows with cut {cut!r}")
    r_ref = ref["rmse_mm"].to_numpy()
    shown = [m for m in methods if (sub["method"] == m).any()]
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, row_heights=[0.68, 0.32], vertical_spacing=0.06)
    for method in shown:
        g = sub[sub["method"] == method]
        z, r = g["z_mm"].to_numpy(), g["rmse_mm"].to_numpy()
        if r.shape != r_ref.shape:
            raise PPNNError(f"degradation figure: {method!r} and {reference!r} have different planes")
        color = _color(method)
        label = SCANNER_METHOD_LABELS.get(method, method)
        lo, hi = g["ci_lo_mm"].to_numpy(), g["ci_hi_mm"].to_numpy()
        for row, scale in ((1, 1.0), (2, r_ref)):
            if np.isfinite(lo).any():
                fig.add_trace(go.Scatter(x=np.concatenate([z, z[::-1]]),
                                         y=np.concatenate([hi / scale, (lo / scale)[::-1]]), fill="toself",
                                         fillcolor=style.rgba(color, 0.18), line=dict(width=0), hoverinfo="skip",
                                         showlegend=False, name=f"{label} 95% CI"), row=row, col=1)
            fig.add_trace(go.Scatter(x=z, y=r / scale, mode="lines", name=label, legendgroup=method,
                                     showlegend=row == 1, line=dict(color=color, width=2)), row=row, col=1)
    fig.update_xaxes(title_text="depth z (mm)", row=2, col=1)
    fig.update_yaxes(title_text="RMSE (mm)", row=1, col=1)
    fig.update_yaxes(title_text=f"/ {SCANNER_METHOD_LABELS.get(reference, reference)}", row=2, col=1)
    style.apply_layout(fig, title=title or f"Trained on ideal data vs on the scanner, measured inputs ({cut})")
    return fig
