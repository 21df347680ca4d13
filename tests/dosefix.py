"""Synthetic equal-dose results (``ppnn-dose/1``) for the figure, page and browser tests: fluence
series with known noise and edge blur, summarised by the library (:func:`ppnn.analysis.dose_study.dose_results`).

Per seed, method and policy: counts 1e5 to 8e5 protons, dose ``1 mGy * n / 1e6``, RSP noise
``a * (n / 1e6)^-1/2 / (1 + 2 s)`` at smoothing ``s`` (mm) with ``a`` of :data:`NOISE` (times
``1 + 0.05 (seed - 2)``, plus ``0.03 seed`` for the PPNN), edge blur ``sqrt(e0^2 + s^2)`` with ``e0``
of :data:`EDGE`: the MLP without cuts is too blurred for MTF10 5 lp/cm (0.683 mm), so its row is not reachable.
"""

from __future__ import annotations

import math

__all__ = ["METHODS", "POLICIES", "COUNTS", "series", "results"]

METHODS = ("mlp", "ppnn", "true")
POLICIES = ("sigma-3", "none")
COUNTS = (100_000, 200_000, 400_000, 800_000)
SMOOTHING_MM = tuple(round(0.05 * i, 2) for i in range(25))
#: noise at 1e6 protons, unsmoothed (%), and the native edge blur (mm) per method x policy
NOISE = {("mlp", "sigma-3"): 6.0, ("mlp", "none"): 9.0, ("ppnn", "sigma-3"): 5.5, ("ppnn", "none"): 8.0,
         ("true", "sigma-3"): 1.2, ("true", "none"): 2.0}
EDGE = {("mlp", "sigma-3"): 0.55, ("mlp", "none"): 0.80, ("ppnn", "sigma-3"): 0.50, ("ppnn", "none"): 0.60,
        ("true", "sigma-3"): 0.30, ("true", "none"): 0.35}


def series(seed: int) -> dict:
    """One seed's series (the fields :func:`ppnn.analysis.dose_study.dose_study_summary` reads)."""
    f = {m: 1.0 + 0.05 * (seed - 2) + (0.03 * seed if m == "ppnn" else 0.0) for m in METHODS}
    points = [{"method": m, "policy": p, "protons": n, "protons_kept": int(0.8 * n), "dose_mean_mGy": n / 1e6,
               "noise_percent": [f[m] * NOISE[m, p] * (n / 1e6) ** -0.5 / (1 + 2 * s) for s in SMOOTHING_MM],
               "edge_sigma_mm": [math.hypot(EDGE[m, p], s) for s in SMOOTHING_MM],
               "mean_abs_rsp_error_percent": 0.3 + 0.01 * seed}
              for m in METHODS for p in POLICIES for n in COUNTS]
    return {"seed": seed, "protons": COUNTS[-1], "angles": 8, "pixel_mm": 1.0, "phantom": "ctp404",
            "physics": "full", "methods": list(METHODS), "policies": list(POLICIES), "counts": list(COUNTS),
            "smoothing_mm": list(SMOOTHING_MM), "points": points}


def results(seeds: tuple[int, ...] = (1, 2, 3)) -> dict:
    """The results file's content of ``seeds`` (JSON-able, as :func:`read_dose_results` returns it)."""
    from ppnn.analysis.dose_study import dose_results

    return dose_results([series(s) for s in seeds])
