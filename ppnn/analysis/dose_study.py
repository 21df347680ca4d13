"""The equal-dose study: the dose an estimator x policy needs for a given RSP noise at matched resolution.

Input: fluence series (:func:`ppnn.imaging.dose_series.make_dose_series`), one per seed, of the same
scan settings.  Per method x policy and seed:

1. **Matched resolution.**  The full-count image's insert edge has an erf-fit blur ``sigma_e``;
   the target MTF10 ``f`` is a Gaussian blur ``sigma_f`` (:func:`~ppnn.imaging.fom.sigma_for_mtf10_mm`).
   A Gaussian post-smoothing of ``s = sqrt(sigma_f^2 - sigma_e^2)`` brings the image to exactly that
   MTF10 (Gaussian blurs add in quadrature), so a sharper path can be smoothed more and so be less
   noisy.  ``sigma_e > sigma_f``: the resolution goal is out of reach at any dose.
2. **Noise against dose.**  The RSP noise at that smoothing (interpolated along the series' smoothing
   widths) at every count.
3. **The dose needed** for noise at most ``target_noise_percent`` (:func:`needed_dose`): interpolated
   inside the series; beyond its highest count, the counting law ``noise ~ dose^-1/2`` from that count
   (flagged ``extrapolated``).  Not a power law fitted to all counts: at the smallest subsets the per-bin
   cuts see a handful of protons per bin and pass outliers, so the noise falls faster than the counting
   law there (slopes near -0.8 at 1e5 to 1e6 protons) and a fitted slope would promise too little dose.

Then, over the seeds: Student-t CIs of the needed dose and of its change against the reference
(default the MLP with 3-sigma cuts), paired by seed (every method sees the same protons).
:func:`answer_sentence` turns the summary into the study's answer.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ppnn import __version__
from ppnn.core.errors import PPNNError
from ppnn.core.jsonable import to_jsonable
from ppnn.imaging.ct import CTConfig
from ppnn.imaging.dose_series import DoseSeriesConfig, default_counts, densest_insert, make_dose_series
from ppnn.imaging.fom import gaussian_mtf10_lp_cm, mean_ci_record, sigma_for_mtf10_mm
from ppnn.io.atomic import write_text_atomic

__all__ = ["DOSE_SCHEMA", "SHIPPED_DOSE_RESULTS", "REFERENCE", "REALISTIC_POLICIES", "run_dose_series", "needed_dose", "dose_study_summary",
           "answer_sentence", "dose_results", "write_dose_results", "read_dose_results"]

DOSE_SCHEMA = "ppnn-dose/1"
#: the benchmark's results file of a source checkout (``bench/bench_dose.py``; absent from a wheel install)
SHIPPED_DOSE_RESULTS = Path(__file__).resolve().parents[2] / "bench" / "results" / "dose.json"
#: the reference of every comparison: the MLP with 3-sigma cuts
REFERENCE = ("mlp", "sigma-3")
#: policies a measurement can use (``oracle`` needs the Monte Carlo's truth)
REALISTIC_POLICIES = ("none", "sigma-1", "sigma-2", "sigma-3", "inverse-variance", "path-variance",
                      "learned-filter")


def run_dose_series(phantom: str, *, seed: int, n_protons: int, n_angles: int, pixel_mm: float,
                    methods: Sequence[str], policies: Sequence[str], levels: int = 5, energy_MeV: float = 200.0,
                    physics: str = "full", hull: str = "none", edge_material: str | None = None,
                    progress: Callable[[int, int], None] | None = None) -> dict:
    """One seed's fluence series of ``phantom`` (counts log-spaced from 1e5 to ``n_protons``); JSON-able.
    ``hull``: as ``CTConfig.hull``; ``edge_material``: the insert whose edge gives the resolution (default
    cortical bone, else the densest insert of the phantom).

    Raises :class:`~ppnn.core.errors.PhysicsConfigError` for bad settings (one line)."""
    ct = CTConfig(phantom=phantom, n_protons=n_protons, n_angles=n_angles, seed=seed, pixel_mm=pixel_mm,
                  energy_MeV=energy_MeV, physics=physics, hull=hull)
    cfg = DoseSeriesConfig(ct, methods=tuple(methods), policies=tuple(policies),
                           counts=default_counts(n_protons, levels=levels),
                           edge_material=edge_material or densest_insert(ct.phantom))
    return to_jsonable(make_dose_series(cfg, progress=progress))


def needed_dose(dose_mGy: np.ndarray, noise_percent: np.ndarray, target_noise_percent: float) -> dict:
    """The dose at which the noise of a series reaches ``target_noise_percent``.

    Inside the series' noise range: log-log interpolation between the two bracketing counts.  Beyond it:
    the counting law ``noise ~ dose^-1/2`` from the nearest end (the highest count when more dose is needed),
    flagged ``extrapolated``.  ``exponent``: the measured log-log slope between the two highest counts
    (-0.5 for pure counting noise).  Raises :class:`PPNNError` with fewer than two finite points.
    """
    d, n = np.asarray(dose_mGy, float), np.asarray(noise_percent, float)
    ok = np.isfinite(d) & np.isfinite(n) & (d > 0) & (n > 0)
    d, n = d[ok], n[ok]
    if d.size < 2:
        raise PPNNError("needed_dose: fewer than two finite (dose, noise) points")
    order = np.argsort(d)
    ld, ln, lt = np.log(d[order]), np.log(n[order]), math.log(target_noise_percent)
    slope = float((ln[-1] - ln[-2]) / (ld[-1] - ld[-2]))
    if lt < ln[-1]:  # quieter than the full count: the counting law from the highest count
        return {"dose_mGy": float(math.exp(ld[-1] + 2.0 * (ln[-1] - lt))), "exponent": slope, "extrapolated": True}
    if lt > ln[0]:  # noisier than the smallest subset
        return {"dose_mGy": float(math.exp(ld[0] + 2.0 * (ln[0] - lt))), "exponent": slope, "extrapolated": True}
    for i in range(ld.size - 1, 0, -1):  # the highest bracketing pair (the noise may not fall monotonically)
        lo, hi = sorted((ln[i - 1], ln[i]))
        if lo <= lt <= hi and ln[i] != ln[i - 1]:
            t = (lt - ln[i - 1]) / (ln[i] - ln[i - 1])
            return {"dose_mGy": float(math.exp(ld[i - 1] + t * (ld[i] - ld[i - 1]))), "exponent": slope,
                    "extrapolated": False}
    return {"dose_mGy": float(math.exp(ld[-1])), "exponent": slope, "extrapolated": False}


def _per_seed(s: dict, method: str, policy: str, sigma_f: float, target: float) -> dict:
    """One seed's figures of ``method`` x ``policy`` (see the module docstring)."""
    pts = sorted((p for p in s["points"] if p["method"] == method and p["policy"] == policy),
                 key=lambda p: p["protons"])
    if not pts:
        raise PPNNError(f"series of seed {s['seed']} has no {method} x {policy}")
    smooth = np.asarray(s["smoothing_mm"], float)
    sigma_e = float(pts[-1]["edge_sigma_mm"][0])
    reach = sigma_e <= sigma_f
    s_need = math.sqrt(sigma_f**2 - sigma_e**2) if reach else 0.0
    s_need = min(s_need, float(smooth[-1]))
    noise = np.array([np.interp(s_need, smooth, p["noise_percent"]) for p in pts])
    dose = np.array([p["dose_mean_mGy"] for p in pts])
    fit = needed_dose(dose, noise, target) if reach else {"dose_mGy": math.inf, "exponent": math.nan,
                                                          "extrapolated": False}
    return {"sigma_edge_mm": sigma_e, "mtf10_lp_cm": gaussian_mtf10_lp_cm(sigma_e), "smoothing_mm": s_need,
            "mtf10_smoothed_lp_cm": gaussian_mtf10_lp_cm(float(np.interp(s_need, smooth, pts[-1]["edge_sigma_mm"]))),
            "dose_mGy": dose.tolist(), "protons": [p["protons"] for p in pts], "noise_percent": noise.tolist(),
            "noise_unsmoothed_percent": [p["noise_percent"][0] for p in pts],
            "mean_abs_rsp_error_percent": pts[-1]["mean_abs_rsp_error_percent"],
            "kept_fraction": pts[-1]["protons_kept"] / pts[-1]["protons"], "reachable": reach, **{
                f"fit_{k}": v for k, v in fit.items()}}  # fmt: skip


def dose_study_summary(series: Sequence[dict], *, target_noise_percent: float = 1.0,
                       target_mtf10_lp_cm: float = 5.0, reference: tuple[str, str] = REFERENCE) -> dict:
    """Per method x policy over the seeds of ``series``: the figures of :func:`_per_seed` with CIs,
    the needed dose and its change (%) against ``reference``, paired by seed."""
    if not series:
        raise PPNNError("dose_study_summary: no series")
    sigma_f = sigma_for_mtf10_mm(target_mtf10_lp_cm)
    first = series[0]
    rows = []
    ref = [_per_seed(s, *reference, sigma_f, target_noise_percent) for s in series]
    for m in first["methods"]:
        for p in first["policies"]:
            if not all(any(q["method"] == m and q["policy"] == p for q in s["points"]) for s in series):
                continue  # not run (a policy that needs a predicted sigma with a method that has none)
            per = [_per_seed(s, m, p, sigma_f, target_noise_percent) for s in series]
            change = [100.0 * (a["fit_dose_mGy"] / r["fit_dose_mGy"] - 1.0)
                      if math.isfinite(r["fit_dose_mGy"]) and math.isfinite(a["fit_dose_mGy"]) else math.nan
                      for a, r in zip(per, ref)]  # an unreachable goal on either side: no change to state
            rows.append({
                "method": m, "policy": p, "realistic": m != "true" and p in REALISTIC_POLICIES,
                "reachable": all(q["reachable"] for q in per),
                "extrapolated": any(q["fit_extrapolated"] for q in per),
                "dose_needed_mGy": mean_ci_record([q["fit_dose_mGy"] for q in per]),
                "dose_change_percent": mean_ci_record(change),
                "noise_exponent": mean_ci_record([q["fit_exponent"] for q in per]),
                **{k: mean_ci_record([q[k] for q in per]) for k in ("mtf10_lp_cm", "mtf10_smoothed_lp_cm", "smoothing_mm",
                                                          "mean_abs_rsp_error_percent", "kept_fraction")},
                "curve": {"dose_mGy": np.mean([q["dose_mGy"] for q in per], axis=0).tolist(),
                          "protons": per[0]["protons"],
                          "noise_percent": [mean_ci_record(v) for v in np.array([q["noise_percent"] for q in per]).T],
                          "noise_unsmoothed_percent": [mean_ci_record(v) for v in
                                                       np.array([q["noise_unsmoothed_percent"] for q in per]).T]},
            })  # fmt: skip
    return {"target_noise_percent": target_noise_percent, "target_mtf10_lp_cm": target_mtf10_lp_cm,
            "target_sigma_mm": sigma_f, "reference": list(reference), "seeds": [s["seed"] for s in series],
            "rows": rows}


def _fmt_ci(d: dict, unit: str = " %", nd: int = 1) -> str:
    m, (lo, hi) = d["mean"], d["ci95"]
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{m:+.{nd}f}{unit}"
    return f"{m:+.{nd}f}{unit} [{lo:+.{nd}f}, {hi:+.{nd}f}]"


def answer_sentence(summary: dict) -> str:
    """The study's answer in words, from :func:`dose_study_summary`: per estimator its dose change against
    the reference with the reference's policy and with its own best realistic policy, then the bound (the
    true path) and whether any realistic estimator x policy saves 20 % with a CI that excludes 0."""
    rows = summary["rows"]
    ref_m, ref_p = summary["reference"]
    ref = f"the MLP with {ref_p} cuts"
    target = f"RSP noise {summary['target_noise_percent']:g} % at MTF10 {summary['target_mtf10_lp_cm']:g} lp/cm"
    ref_row = next((r for r in rows if (r["method"], r["policy"]) == (ref_m, ref_p)), None)
    if ref_row is None or not ref_row["reachable"]:
        return (f"{ref[0].upper()}{ref[1:]} does not reach MTF10 {summary['target_mtf10_lp_cm']:g} lp/cm in these "
                "images (pixels too coarse or paths too blurred), so no dose can be compared at that resolution.")
    d = ref_row["dose_needed_mGy"]
    text = (f"For the same {target}, {ref} needs {d['mean']:.2f} mGy" + (
        f" [{d['ci95'][0]:.2f}, {d['ci95'][1]:.2f}]" if d["ci95"][0] is not None else "") + "; against it (dose change, "
        "mean [95 % CI] over the seeds, paired)")
    same, best = [], []
    for m in dict.fromkeys(r["method"] for r in rows if r["method"] not in (ref_m, "true")):
        own = [r for r in rows if r["method"] == m and r["realistic"] and r["reachable"]]
        same += [f"{m} {_fmt_ci(r['dose_change_percent'])}" for r in own if r["policy"] == ref_p]
        if own:
            b = min(own, key=lambda r: r["dose_needed_mGy"]["mean"])
            best.append(f"{m} x {b['policy']} {_fmt_ci(b['dose_change_percent'])}")
    mlp_best = [r for r in rows if r["method"] == ref_m and r["realistic"] and r["reachable"] and r["policy"] != ref_p]
    b = min(mlp_best, key=lambda r: r["dose_needed_mGy"]["mean"]) if mlp_best else None
    if b is not None and b["dose_needed_mGy"]["mean"] < d["mean"]:  # another policy of the reference's path helps
        best.append(f"{ref_m} x {b['policy']} {_fmt_ci(b['dose_change_percent'])}")
    text += (f": with the same cuts {', '.join(same)}" if same else "") + (
        f"; with each path's least-dose policy {', '.join(best)}" if best else "") + "."
    bound = [r for r in rows if r["method"] == "true" and r["reachable"]]
    if bound:
        b = min(bound, key=lambda r: r["dose_needed_mGy"]["mean"])
        text += f" The bound, the true path with policy {b['policy']}: {_fmt_ci(b['dose_change_percent'])}."
    sure = [r for r in rows if r["realistic"] and r["dose_change_percent"]["ci95"][1] is not None
            and r["dose_change_percent"]["ci95"][1] < 0.0]  # a saving whose CI excludes 0
    if sure:
        b = min(sure, key=lambda r: r["dose_change_percent"]["mean"])
        saved = -b["dose_change_percent"]["mean"]
        text += (f" The largest saving of a realistic estimator x policy whose CI excludes 0: {b['method']} x "
                 f"{b['policy']}, {saved:.1f} % less dose; "
                 + ("it reaches the 20 % goal." if saved >= 20.0 else f"{20.0 - saved:.1f} points short of 20 %."))
    else:
        text += " No realistic estimator x policy saves dose with a CI that excludes 0."
    if any(r["extrapolated"] for r in rows):
        text += (" Needed doses beyond the simulated counts are extrapolated from the highest count along the "
                 "counting law (noise ~ dose^-1/2; the noise-dose slopes measured there are listed).")
    return text


def dose_results(series: Sequence[dict], **extra) -> dict:
    """The results file's content: the series, their summary and the answer (``extra`` keys added)."""
    summary = dose_study_summary(series)
    return to_jsonable({"schema": DOSE_SCHEMA, "software_version": __version__, "series": list(series),
                        "summary": summary, "answer": answer_sentence(summary), **extra})


def write_dose_results(path: str | os.PathLike, results: dict) -> None:
    """Write ``results`` as JSON atomically (parent folders created)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(results, indent=1, allow_nan=True) + "\n")


def read_dose_results(path: str | os.PathLike) -> dict:
    """Read a results file of :func:`write_dose_results`; one-line :class:`PPNNError` if it is not one."""
    try:
        d = json.loads(open(path, encoding="utf-8").read())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PPNNError(f"{path}: not a dose results file ({type(e).__name__})") from None
    if not isinstance(d, dict) or d.get("schema") != DOSE_SCHEMA:
        raise PPNNError(f"{path}: not a dose results file (schema is not {DOSE_SCHEMA})")
    return d
