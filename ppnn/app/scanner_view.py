"""The Scanner page's computations and figures (no Streamlit): pick or edit a scanner, simulate a
small set through it, and compare the path estimators on what it measures.

Thin layer over :mod:`ppnn.sim.scanner` (the validated description), :func:`ppnn.sim.transport.simulate`
and :mod:`ppnn.analysis.scanner_figures` (tables and figures); :mod:`ppnn.app.cached` keys these functions on
the widget values, and ``pages/13_Scanner.py`` only draws.  The phantom is the study's 200 mm of
water at 200 MeV, the set-up of the shipped scanner-trained PPNN (docs/scanner.md).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ppnn.analysis import scanner_figures as asc
from ppnn.analysis import style
from ppnn.analysis.figure_views import FigureView
from ppnn.analysis.rmse import rmse_vs_depth_figure
from ppnn.core.errors import ModelError, PPNNError
from ppnn.nn.shipped import SHIPPED_MODELS_DIR, list_shipped_models, select_shipped_model
from ppnn.sim.phantom import water_phantom
from ppnn.sim.scanner import (BEAM_KINDS, SCANNER_NAMES, BeamShape, EnergyDetector, Scanner, TrackerPlane,
                              load_scanner)
from ppnn.sim.transport import SimulationConfig, simulate

__all__ = [
    "SCANNERS",
    "BEAM_KINDS",
    "PHYSICS",
    "CUTS",
    "PAGE_METHODS",
    "METHOD_LABELS",
    "SWEEP_PARAMETERS",
    "SWEEP_METRICS",
    "ENERGY_MEV",
    "THICKNESS_MM",
    "SWEEPS_CSV",
    "COMPARISON_MODELS_DIR",
    "ScannerEdit",
    "edit_defaults",
    "build_scanner",
    "scanner_table",
    "simulate_scanner",
    "page_models",
    "rmse_view",
    "degradation_view",
    "sweep_table",
    "sweep_view",
]

#: the shipped scanners (ppnn/sim/scanners/*.toml)
SCANNERS: tuple[str, ...] = tuple(SCANNER_NAMES)
PHYSICS: tuple[str, ...] = ("full", "em")
#: the page's cuts: none, or 3 sigma on the measured exit energy and angle differences
CUTS: dict[str, float | None] = {"no cut": None, "3 sigma": 3.0}
#: the methods offered: the estimators for measured data and the two PPNN models of the comparison
PAGE_METHODS: tuple[str, ...] = (*asc.SCANNER_METHODS, "ppnn-measured", "ppnn-plus-measured", "ppnn-study")
METHOD_LABELS: dict[str, str] = {m: asc.SCANNER_METHOD_LABELS.get(m, m) for m in PAGE_METHODS}
#: the sweeps of :data:`SWEEPS_CSV`: parameter -> label
SWEEP_PARAMETERS: dict[str, str] = {"sigma_p_mm": "tracker resolution sigma_p", "x_over_X0": "material x/X0",
                                    "divergence_sigma_rad": "beam divergence"}
SWEEP_METRICS: dict[str, str] = {"mean_rmse_mm": "mean over depth", "entry_rmse_mm": "at the entrance face",
                                 "mid_rmse_mm": "in the middle", "exit_rmse_mm": "at the exit face",
                                 "max_rmse_mm": "maximum over depth"}
#: the page's set-up: 200 MeV protons through 200 mm of water (as the scanner-trained PPNN)
ENERGY_MEV = 200.0
THICKNESS_MM = 200.0
#: the sweep table of docs/scanner.md ("Sweeps"), package data of ppnn.app (``ppnn/app/data/scanner_sweeps.csv``)
#: the models the page compares: the shipped ones (the only models trained on a scanner's measurement,
#: beside the ideal-data PPNN they are compared with), whatever the user's model folder holds
COMPARISON_MODELS_DIR: Path = SHIPPED_MODELS_DIR
SWEEPS_CSV: Path = Path(str(resources.files("ppnn.app").joinpath("data", "scanner_sweeps.csv")))


@dataclasses.dataclass(frozen=True)
class ScannerEdit:
    """The page's editable parameters of a scanner (all planes alike, two per side).

    Parameters
    ----------
    sigma_p_mm : position resolution of every plane, mm
    x_over_X0_percent : material of every plane in % of a radiation length of silicon
    inner_distance_mm : distance of the inner plane of each pair from the phantom face, mm
    pair_spacing_mm : distance between the two planes of a pair, mm
    energy_resolution_percent : relative sigma of the residual-energy reading, %
    beam_kind : one of :data:`ppnn.sim.scanner.BEAM_KINDS`
    divergence_mrad : Gaussian sigma of the beam's projected angles, mrad
    field_mm : full width (x and y) of a parallel, cone or scanned field at z = 0, mm
    source_distance_mm : cone beam: source distance upstream of the entrance face, mm
    spot_sigma_mm : Gaussian spot size (pencil, scanned) or source size (cone), mm
    spot_spacing_mm : scanned beam: grid pitch of the spots over the field, mm
    """

    sigma_p_mm: float = 0.0658
    x_over_X0_percent: float = 0.85
    inner_distance_mm: float = 50.0
    pair_spacing_mm: float = 100.0
    energy_resolution_percent: float = 1.0
    beam_kind: str = "pencil"
    divergence_mrad: float = 0.0
    field_mm: float = 100.0
    source_distance_mm: float = 2000.0
    spot_sigma_mm: float = 0.0
    spot_spacing_mm: float = 20.0


def edit_defaults(name: str) -> ScannerEdit:
    """The edit fields of the shipped scanner ``name`` (its first upstream plane, detector and beam)."""
    sc = load_scanner(name)
    kw: dict[str, Any] = {}
    if sc.has_planes:
        near = sorted(sc.upstream, key=lambda p: p.distance_mm)
        kw.update(sigma_p_mm=near[0].sigma_p_mm, x_over_X0_percent=100.0 * near[0].radiation_lengths,
                  inner_distance_mm=near[0].distance_mm, pair_spacing_mm=near[1].distance_mm - near[0].distance_mm)
    else:
        kw.update(sigma_p_mm=0.0, x_over_X0_percent=0.0)
    kw["energy_resolution_percent"] = sc.energy_detector.resolution_percent
    if sc.beam is not None:
        b = sc.beam
        kw.update(beam_kind=b.kind, divergence_mrad=1e3 * b.divergence_sigma_rad, spot_sigma_mm=b.spot_sigma_mm)
        if b.field_x_mm > 0:
            kw["field_mm"] = b.field_x_mm
        if b.source_distance_mm > 0:
            kw["source_distance_mm"] = b.source_distance_mm
        if b.spot_spacing_mm > 0:
            kw["spot_spacing_mm"] = b.spot_spacing_mm
    return ScannerEdit(**kw)


def build_scanner(base: str, edit: ScannerEdit | None = None) -> Scanner:
    """The shipped scanner ``base``, or (``edit`` given) two x-y silicon planes per side with ``edit``'s values.

    The edited scanner keeps the base's gap; it is named ``"<base> (edited)"``.  Invalid values
    raise :class:`~ppnn.core.errors.PPNNError` with one line naming the parameter (the scanner's
    own validation, :mod:`ppnn.sim.scanner`).
    """
    sc = load_scanner(base)
    if edit is None:
        return sc
    x0 = float(edit.x_over_X0_percent) / 100.0
    if not math.isfinite(x0):
        raise PPNNError(f"x/X0 must be a finite number, got {edit.x_over_X0_percent!r} %")

    def side() -> tuple[TrackerPlane, ...]:
        d0, dd = float(edit.inner_distance_mm), float(edit.pair_spacing_mm)
        if not dd > 0:
            raise PPNNError(f"pair spacing must be > 0 mm, got {dd:g} mm")
        return tuple(TrackerPlane(distance_mm=d, sigma_p_mm=float(edit.sigma_p_mm), material="G4_Si",
                                  x_over_X0=x0) for d in (d0, d0 + dd))

    kind = str(edit.beam_kind)
    field = float(edit.field_mm) if kind in ("parallel", "cone", "scanned") else 0.0
    beam = BeamShape(kind=kind, divergence_sigma_rad=float(edit.divergence_mrad) / 1e3 if kind != "cone" else 0.0,
                     spot_sigma_mm=float(edit.spot_sigma_mm), field_x_mm=field, field_y_mm=field,
                     source_distance_mm=float(edit.source_distance_mm) if kind == "cone" else 0.0,
                     spot_spacing_mm=float(edit.spot_spacing_mm) if kind == "scanned" else 0.0)
    return dataclasses.replace(
        sc, name=f"{sc.name} (edited)", description=f"{sc.name} with the Scanner page's parameters",
        upstream=side(), downstream=side(),
        energy_detector=EnergyDetector(resolution_percent=float(edit.energy_resolution_percent)),
        beam=None if kind == "pencil" and beam.divergence_sigma_rad == 0 and beam.spot_sigma_mm == 0 else beam)


def scanner_table(sc: Scanner) -> pd.DataFrame:
    """One row per tracker plane: ``side, distance_mm, z_mm, sigma_p_mm, material, thickness_mm, x_over_X0``."""
    rows = []
    for side, planes, sign, face in (("upstream", sc.upstream, -1.0, 0.0), ("downstream", sc.downstream, 1.0,
                                                                              THICKNESS_MM)):
        for p in planes:
            rows.append({"side": side, "distance_mm": p.distance_mm, "z_mm": face + sign * p.distance_mm,
                         "sigma_p_mm": p.sigma_p_mm, "material": p.material, "thickness_mm": p.thickness_mm,
                         "x_over_X0": p.radiation_lengths})
    return pd.DataFrame(rows, columns=["side", "distance_mm", "z_mm", "sigma_p_mm", "material", "thickness_mm",
                                       "x_over_X0"])


def simulate_scanner(sc: Scanner, protons: int, seed: int, physics: str = "full",
                     progress: Callable[[int, int], None] | None = None) -> Any:
    """``protons`` primaries of :data:`ENERGY_MEV` through :data:`THICKNESS_MM` of water and ``sc``
    (seeded); returns the TrackSet with the true path and the measured fields."""
    if physics not in PHYSICS:
        raise PPNNError(f"physics must be one of {', '.join(PHYSICS)}, got {physics!r}")
    cfg = SimulationConfig(phantom=water_phantom(THICKNESS_MM), energy_MeV=ENERGY_MEV, physics=physics,
                           n_protons=int(protons), seed=int(seed), scanner=sc)
    return simulate(cfg, progress=progress or False)


def page_models(base: str, physics: str, models_dir: Path | None, z_mm: np.ndarray) -> dict[str, tuple[Path, str]]:
    """The PPNN models of the comparison for a scanner derived from the shipped ``base``.

    ``ppnn-measured`` / ``ppnn-plus-measured``: the PPNN / PPNN+ trained on ``base``'s measurement
    (the shipped-model rule with ``scanner=base``), absent when there is none; ``ppnn-study``: the
    PPNN trained on ideal data.
    Returns method -> (model directory, registry method); missing models are left out.
    """
    phantom = water_phantom(THICKNESS_MM).to_json_dict()
    trained_for = {m["path"]: m["scanner"] for m in list_shipped_models(models_dir)}
    out: dict[str, tuple[Path, str]] = {}
    for name, scanner, arch in (("ppnn-measured", base, "ppnn"), ("ppnn-plus-measured", base, "ppnn-plus"),
                                ("ppnn-study", None, "ppnn")):
        try:
            path = select_shipped_model(energy_MeV=ENERGY_MEV, z_mm=z_mm, phantom=phantom, physics=physics,
                                        models_dir=models_dir, scanner=scanner, arch=arch)
        except ModelError:
            continue
        if scanner is not None and (base == "ideal" or trained_for.get(path) != base):
            continue  # the rule fell back to an ideal-data model: not trained on this scanner
        out[name] = (path, arch)
    return out


def rmse_view(ts: Any, methods: Sequence[str], cut: str, models: Mapping[str, tuple[Path, str]], *,
              n_boot: int = 32, seed: int = 0) -> FigureView:
    """RMSE vs depth on the measured inputs of ``ts`` for each chosen method.

    ``models`` (:func:`page_models`) supplies the PPNN methods; a chosen PPNN without a model is
    left out (the page says so).
    """
    if cut not in CUTS:
        raise PPNNError(f"cut must be one of {', '.join(CUTS)}, got {cut!r}")
    plain = [m for m in methods if m in asc.SCANNER_METHODS]
    nets = {m: models[m] for m in methods if m in models}
    if not plain and not nets:
        raise PPNNError("pick at least one method")
    table = asc.comparison_table(ts, plain, models=nets, ks=(CUTS[cut],), dataset=str(ts.meta.extra.get(
        "scanner", {}).get("name", "scanner")), n_boot=n_boot, seed=seed)
    fig = rmse_vs_depth_figure(table.assign(method=table["method"].map(lambda m: METHOD_LABELS.get(m, m))),
                               title=f"RMSE vs depth on measured data ({cut})")
    for trace in fig.data:  # one distinct colour per method (the figure's own colours hash the labels)
        method = next((m for m in table["method"].unique() if f": {METHOD_LABELS.get(m, m)}," in trace.name), None)
        if method is not None:
            color = asc.SCANNER_METHOD_COLORS.get(method)
            if color is not None:
                trace.line.color = color
                if trace.fill:
                    trace.fillcolor = style.rgba(color, 0.18)
    return FigureView(fig, table)


def degradation_view(table: pd.DataFrame, cut: str) -> FigureView | None:
    """The figure and its rows of :func:`ppnn.analysis.scanner_figures.degradation_figure` when ``table`` has the study's
    PPNN and the tracker-aware MLP; None otherwise."""
    have = set(table["method"])
    if not {"ppnn-study", "mlp-tracker"} <= have:
        return None
    keep = table[table["method"].isin(["ppnn-study", "ppnn-measured", "mlp-tracker"])]
    return FigureView(asc.degradation_figure(keep, cut=cut), keep)


def sweep_table(path: Path | None = None, *, fallback_protons: int = 3000, seed: int = 1) -> tuple[pd.DataFrame, str]:
    """(table, note): the sweeps of ``path`` (default :data:`SWEEPS_CSV`); when the file is absent, a
    small recomputation (3 points per sweep, ``fallback_protons`` primaries each, no and 3 sigma cut)."""
    p = SWEEPS_CSV if path is None else Path(path)
    if p.is_file():
        df = pd.read_csv(p)
        return df, f"from {p.name} (20 000 primaries per point, silicon-strip base, full physics)"
    parts = []
    for k in (None, 3.0):
        parts += [asc.tracker_sweep_table("sigma_p_mm", (0.0, 0.1, 0.3), n_protons=fallback_protons, seed=seed, k=k),
                  asc.tracker_sweep_table("x_over_X0", (0.0, 0.005, 0.01), n_protons=fallback_protons, seed=seed,
                                          k=k),
                  asc.divergence_sweep_table((0.0, 0.005, 0.01), n_protons=fallback_protons, seed=seed, k=k)]
    note = f"recomputed small ({fallback_protons:,} primaries per point, seed {seed})"
    return pd.concat(parts, ignore_index=True), note


def sweep_view(df: pd.DataFrame, parameter: str, metric: str, cut: str) -> FigureView:
    """One sweep of ``df`` (:func:`sweep_table`), ``metric`` vs the swept value, one cut."""
    if parameter not in SWEEP_PARAMETERS:
        raise PPNNError(f"sweep: expected one of {', '.join(SWEEP_PARAMETERS)}, got {parameter!r}")
    if metric not in SWEEP_METRICS:
        raise PPNNError(f"sweep metric: expected one of {', '.join(SWEEP_METRICS)}, got {metric!r}")
    sub = df[(df["parameter"] == parameter) & (df["cut"] == cut)]
    if sub.empty:
        raise PPNNError(f"sweep: no {parameter} rows with cut {cut!r} in the table")
    title = f"RMSE {SWEEP_METRICS[metric]} vs {SWEEP_PARAMETERS[parameter]} ({cut})"
    return FigureView(asc.sweep_figure(sub, metric=metric, title=title), sub.reset_index(drop=True))
