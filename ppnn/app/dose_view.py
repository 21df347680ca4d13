"""The Dose page's data and figures (no Streamlit): the equal-dose study's results file or a new run,
filtered figure views, the headline table and the dose-range choices.

Thin layer over :mod:`ppnn.analysis.dose_study` (the study, its results file) and
:mod:`ppnn.analysis.dose_figures` (figures, tables); :mod:`ppnn.app.cached` wraps these in bounded
caches and ``pages/15_Dose.py`` only draws.  :mod:`ppnn.analysis.dose_study` imports the imaging
package (scipy.stats, numba kernels): it is imported on first use, so other pages do not pay for it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.analysis import dose_figures
from ppnn.analysis.figure_views import FigureView, dose_view
from ppnn.app.settings import AppSettings
from ppnn.core.errors import PPNNError

__all__ = ["PHANTOMS", "METHODS", "POLICIES", "METHOD_LABELS", "REFERENCE", "MAX_PROTONS", "MAX_SEEDS", "DoseRequest",
           "results_path", "load_results", "run_study", "result_options", "range_options", "run_caption", "views"]

#: phantoms of a new run: a uniform centre (the noise disc) and a cortical-bone insert (the edge)
PHANTOMS: tuple[str, ...] = ("ctp404",)
#: estimators of a new run (those of bench/bench_dose.py) and the Monte Carlo path
METHODS: tuple[str, ...] = ("mlp", "csp", "ppnn", "ppnn-plus", "true")
METHOD_LABELS: dict[str, str] = {"mlp": "MLP", "csp": "CSP", "ppnn": "PPNN", "ppnn-plus": "PPNN+", "true": "true path"}
#: policies of a new run (ppnn.imaging.policies; oracle needs the Monte Carlo's truth)
POLICIES: tuple[str, ...] = ("sigma-3", "none", "inverse-variance", "oracle", "sigma-2", "sigma-1")
#: the reference of every comparison (:data:`ppnn.analysis.dose_study.REFERENCE`), always part of a new run
REFERENCE: tuple[str, str] = ("mlp", "sigma-3")
MAX_PROTONS = 2_000_000
MAX_SEEDS = 3


@dataclass(frozen=True)
class DoseRequest:
    """A new run of the study from the page's form: ``seeds`` scans (seeds 1 .. ``seeds``) of ``phantom``
    with ``protons`` primaries, ``angles`` projections and ``pixel_mm`` pixels (200 MeV, full physics),
    images of every method x policy (the reference MLP x sigma-3 added first when missing).

    Raises :class:`~ppnn.core.errors.PPNNError` (one line) naming the first bad field.
    """

    phantom: str
    methods: tuple[str, ...]
    policies: tuple[str, ...]
    protons: int
    seeds: int
    pixel_mm: float
    angles: int

    def __post_init__(self) -> None:
        if self.phantom not in PHANTOMS:
            raise PPNNError(f"phantom: expected one of {', '.join(PHANTOMS)}, got {self.phantom!r}")
        for name, values, known in (("methods", self.methods, METHODS), ("policies", self.policies, POLICIES)):
            bad = [v for v in values if v not in known]
            if bad:
                raise PPNNError(f"{name}: unknown {bad[0]!r}; known: {', '.join(known)}")
        if not (10_000 <= int(self.protons) <= MAX_PROTONS):
            raise PPNNError(f"protons: expected 10,000 to {MAX_PROTONS:,}, got {self.protons:,}")
        if not (1 <= int(self.seeds) <= MAX_SEEDS):
            raise PPNNError(f"seeds: expected 1 to {MAX_SEEDS}, got {self.seeds}")
        if not (math.isfinite(self.pixel_mm) and 0.25 <= self.pixel_mm <= 2.0):
            raise PPNNError(f"pixel: expected 0.25 to 2 mm, got {self.pixel_mm!r} mm")
        if not (2 <= int(self.angles) <= 360):
            raise PPNNError(f"angles: expected 2 to 360, got {self.angles}")
        object.__setattr__(self, "methods", tuple(dict.fromkeys((REFERENCE[0], *self.methods))))
        object.__setattr__(self, "policies", tuple(dict.fromkeys((REFERENCE[1], *self.policies))))


def results_path(settings: AppSettings) -> Path:
    """The results file the page shows as shipped: ``PPNN_APP_DOSE_RESULTS``, else the benchmark's
    (:data:`ppnn.analysis.dose_study.SHIPPED_DOSE_RESULTS`)."""
    if settings.dose_results is not None:
        return Path(settings.dose_results)
    from ppnn.analysis.dose_study import SHIPPED_DOSE_RESULTS  # the study's imports: on first use

    return SHIPPED_DOSE_RESULTS


def load_results(path: Path) -> dict[str, Any]:
    """:func:`ppnn.analysis.dose_study.read_dose_results` (one-line :class:`PPNNError` if not a results file)."""
    from ppnn.analysis.dose_study import read_dose_results

    res = read_dose_results(path)
    if not isinstance(res.get("summary"), dict) or not res["summary"].get("rows"):
        raise PPNNError(f"{path}: a dose results file without a summary")
    return res


def run_study(req: DoseRequest, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """The results of a new run (as the file holds them): one series per seed
    (:func:`ppnn.analysis.dose_study.run_dose_series`), then :func:`~ppnn.analysis.dose_study.dose_results`.
    ``progress(done, total)`` per projection over all seeds."""
    from ppnn.analysis.dose_study import dose_results, run_dose_series

    series = []
    total = req.seeds * req.angles
    for i, seed in enumerate(range(1, req.seeds + 1)):
        cb = None if progress is None else (lambda k, n, i=i: progress(i * req.angles + k, total))
        series.append(run_dose_series(req.phantom, seed=seed, n_protons=req.protons, n_angles=req.angles,
                                      pixel_mm=req.pixel_mm, methods=req.methods, policies=req.policies,
                                      progress=cb))
    return dose_results(series)


def result_options(results: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    """(methods, policies) of the results' summary, in its order."""
    rows = dose_figures.dose_rows(results["summary"])
    return list(dict.fromkeys(r["method"] for r in rows)), list(dict.fromkeys(r["policy"] for r in rows))


def range_options(results: Mapping[str, Any]) -> list[float]:
    """Dose values (mGy) of the range slider: 1-2-5 steps from below the smallest to above the largest
    dose of the curves and the needed doses (finite ones)."""
    doses = [v for r in dose_figures.dose_rows(results["summary"]) for v in r["curve"]["dose_mGy"] if v]
    doses += [m for r in results["summary"]["rows"] if (m := dose_figures.ci_value(r["dose_needed_mGy"])[0]) > 0]
    d = np.asarray([v for v in doses if math.isfinite(v) and v > 0], float)
    if d.size == 0:
        return [0.001, 1000.0]
    lo, hi = math.floor(math.log10(d.min())), math.ceil(math.log10(d.max()))
    grid = [round(m * 10.0**e, 12) for e in range(lo, hi + 1) for m in (1.0, 2.0, 5.0)]
    first = max(v for v in grid if v <= d.min())
    last = min((v for v in grid if v >= d.max()), default=grid[-1])
    return [v for v in grid if first <= v <= last]


def run_caption(results: Mapping[str, Any]) -> str:
    """One line: seeds, phantom, protons, angles, pixel, physics of the results' series, and the targets."""
    s, series = results["summary"], results.get("series") or [{}]
    first = series[0]
    seeds = ", ".join(str(v) for v in s.get("seeds", []))
    return (f"{len(series)} seed(s) ({seeds}) of {first.get('phantom', '?')}: {first.get('protons', 0):,} protons, "
            f"{first.get('angles', '?')} angles, {first.get('pixel_mm', '?')} mm pixels, {first.get('physics', '?')} "
            f"physics; target RSP noise {s['target_noise_percent']:g} % at MTF10 {s['target_mtf10_lp_cm']:g} lp/cm; "
            f"reference {' x '.join(s.get('reference', REFERENCE))}")


def views(results: Mapping[str, Any], methods: Sequence[str], policies: Sequence[str],
          dose_range_mGy: tuple[float, float] | None) -> dict[str, Any]:
    """``curves``: the ``dose`` figure view (its summary: the headline table); ``mtf``: the native MTF10
    bars with the headline table; both of the picked methods and policies."""
    curves = dose_view(results, list(methods), list(policies), dose_range_mGy)
    mtf = FigureView(dose_figures.mtf10_figure(results["summary"], list(methods), list(policies)), curves.summary)
    return {"curves": curves, "mtf": mtf}
