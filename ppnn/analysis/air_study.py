"""The objects-in-air imaging benchmark's records: summary over seeds, goals and the merge of a later run.

``bench/bench_imaging.py air`` scans each phantom in air per seed and stores one record per seed and
phantom (``per_seed[seed][phantom]``): per method key (``slp``, ``slp+hull``, ..., ``true``) the
figures of its image (:func:`air_summary` lists them).  This module holds what works on those records
alone (no scan):

* :func:`air_method_keys` - the method keys of a run's methods (``<m>`` without the hull but those of
  :data:`AIR_HULL_ONLY`, ``<m>+hull`` with it);
* :func:`air_summary` - mean and Student-t 95 % CI over the seeds; :func:`air_goals` - the goals at
  the CI bounds;
* :func:`check_air_merge`, :func:`merge_air_record` - methods run later for the same seeds added to a
  results file: the configuration must be the file's, and the true path's figures and dose the stored
  ones (the transport is deterministic per seed: the same protons), else :class:`PPNNError`.
"""

from __future__ import annotations

import json
import math

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.imaging.fom import mean_ci_record, rod_fit_at_bound
from ppnn.imaging.path_models import TRUE_PATH

__all__ = ["AIR_HULL_ONLY", "LEARNED_KEY", "MLP_KEY", "air_method_keys", "rod_value", "rods_median", "air_summary",
           "ci_above", "air_goals", "same_json", "same_stored", "check_air_merge", "merge_air_record"]

#: the methods run with the hull only (the PPNN family: no form for an object in air without a hull)
AIR_HULL_ONLY: tuple[str, ...] = ("ppnn-plus",)
#: the goals' learned path and the MLP it is compared with (both with the hull)
LEARNED_KEY, MLP_KEY = "ppnn-plus+hull", "mlp+hull"


def air_method_keys(methods: list[str]) -> list[str]:
    """The result keys of ``methods`` (the true path left out): each without the hull (not those of
    :data:`AIR_HULL_ONLY`), then each with it (``<m>+hull``)."""
    return [*(m for m in methods if m not in AIR_HULL_ONLY), *(f"{m}+hull" for m in methods)]


def rod_value(fit: dict, key: str) -> float:
    """A rod fit's ``key``; NaN for a fit that failed or stopped at a bound (:func:`rod_fit_at_bound`; 1 mm rods)."""
    ok = math.isfinite(fit["sigma_mm"]) and not fit.get("at_bound", rod_fit_at_bound(fit, 1.0))
    return float(fit[key]) if ok else float("nan")


def _rods_ci(rod_lists: list[list[dict]]) -> list[dict]:
    return [{"rod": rod["rod"], "r_axis_mm": rod["r_axis_mm"],
             **{f: mean_ci_record([rod_value(rods[i], f) for rods in rod_lists]) for f in ("sigma_mm", "mtf10_lp_cm")},
             "fits_at_bound": sum(not math.isfinite(rod_value(rods[i], "sigma_mm")) for rods in rod_lists)}
            for i, rod in enumerate(rod_lists[0])]


def rods_median(rods: list[dict]) -> float:
    """Median MTF10 (lp/cm) over the rods whose fit stands (robust: MTF10 goes as 1 / sigma)."""
    return float(np.nanmedian([rod_value(x, "mtf10_lp_cm") for x in rods]))


def air_summary(per_seed: dict) -> dict:
    """Per phantom and method key, mean and 95 % CI over the seeds done: mean |RSP error| and each insert's error
    (ctp404-air), each rod's sigma and MTF10 (spiral-rods; also of the truth image: the pixels' own blur; a fit
    at a bound left out and counted), the median MTF10 over the rods, the hull's paired gain in it and the learned
    path's paired difference from the MLP's (``minus_mlp_median_mtf10_lp_cm``, both with the hull), the head
    ROIs' errors (forbild-head).  A method key over the records that have it (``seeds``: how many)."""
    ci = mean_ci_record
    out: dict = {}
    for name in dict.fromkeys(p for s in per_seed.values() for p in s):
        recs = [s[name] for s in per_seed.values() if name in s]
        out[name] = {"seeds": len(recs), "methods": {}}
        for m in dict.fromkeys(k for r in recs for k in r["methods"]):
            rows = [r["methods"][m] for r in recs if m in r["methods"]]
            d: dict = {"seeds": len(rows)}
            if "inserts" in rows[0]:
                d["mean_abs_rsp_error_percent"] = ci([r["mean_abs_rsp_error_percent"] for r in rows])
                d["insert_error_percent"] = {ins["insert"]: ci([r["inserts"][i]["error_percent"] for r in rows])
                                             for i, ins in enumerate(rows[0]["inserts"])}
            if "rods" in rows[0]:
                d["rods"] = _rods_ci([r["rods"] for r in rows])
                d["median_mtf10_lp_cm"] = ci([rods_median(r["rods"]) for r in rows])
                pairs = [r["methods"] for r in recs if m in r["methods"] and f"{m}+hull" in r["methods"]]
                if pairs:
                    d["hull_gain_median_mtf10_lp_cm"] = ci([rods_median(r[f"{m}+hull"]["rods"])
                                                            - rods_median(r[m]["rods"]) for r in pairs])
                mlp = [r["methods"] for r in recs if m == LEARNED_KEY and m in r["methods"] and MLP_KEY in r["methods"]]
                if mlp:
                    d["minus_mlp_median_mtf10_lp_cm"] = ci([rods_median(r[m]["rods"]) - rods_median(r[MLP_KEY]["rods"])
                                                            for r in mlp])
            if "rois" in rows[0]:
                d["rois"] = {k: {f: ci([r["rois"][k][f] for r in rows])
                                 for f in ("error_percent", "mean_abs_error_percent")} for k in rows[0]["rois"]}
            out[name]["methods"][m] = d
        if "truth_rods" in recs[0]:
            out[name]["truth_rods"] = _rods_ci([r["truth_rods"] for r in recs])
    return out


def ci_above(a: dict, b: dict) -> bool:
    """True when the 95 % CI of ``a`` lies wholly above that of ``b`` (records of :func:`mean_ci_record`; both
    bounds finite)."""
    return bool(np.isfinite([a["ci95"][0], b["ci95"][1]]).all() and a["ci95"][0] > b["ci95"][1])


def air_goals(summary: dict, learned: str = LEARNED_KEY, mlp: str = MLP_KEY) -> dict:
    """The air goals at the 95 % CI bounds, from :func:`air_summary`.

    ctp404-air: the mean |RSP error|'s upper bound <= 0.5 % with MLP and the hull (``upper_bound_percent``) and
    with the learned path (``<learned>_upper_bound_percent``).  spiral-rods: the learned path's MTF10 above the
    MLP's with non-overlapping CIs, in the median over the rods or at a rod (``..._above_at_r_axis_mm``: those
    rods' distances from the axis, mm; ``..._below_at_r_axis_mm``: where the MLP's lies above); the true path's
    median beside it (the bound).  A key whose methods are missing is left out.
    """
    ms = summary.get("ctp404-air", {}).get("methods", {})
    out: dict = {}
    for m, k in ((mlp, "upper_bound_percent"), (learned, f"{learned}_upper_bound_percent")):
        if m in ms:
            ub = ms[m]["mean_abs_rsp_error_percent"]["ci95"][1]
            out.update({f"ctp404-air_{m}_rsp_error_upper_bound_le_0_5": bool(ub <= 0.5), k: ub})
    sp = summary.get("spiral-rods", {}).get("methods", {})
    if learned in sp and mlp in sp:
        pairs = list(zip(sp[learned]["rods"], sp[mlp]["rods"]))
        median = ci_above(sp[learned]["median_mtf10_lp_cm"], sp[mlp]["median_mtf10_lp_cm"])
        above = [a["r_axis_mm"] for a, b in pairs if ci_above(a["mtf10_lp_cm"], b["mtf10_lp_cm"])]
        out.update({f"spiral-rods_{learned}_mtf10_above_{mlp}": bool(median or above),
                    f"spiral-rods_{learned}_median_mtf10_above_{mlp}": median,
                    f"spiral-rods_{learned}_above_at_r_axis_mm": above,
                    f"spiral-rods_{learned}_below_at_r_axis_mm": [
                        a["r_axis_mm"] for a, b in pairs if ci_above(b["mtf10_lp_cm"], a["mtf10_lp_cm"])],
                    "spiral-rods_true_median_mtf10_lp_cm": sp.get(TRUE_PATH, {}).get("median_mtf10_lp_cm")})
    return out


def same_json(x, y) -> bool:
    """Equal as JSON (a NaN equals a NaN; a float survives the results file's encoding unchanged)."""
    return json.dumps(x, sort_keys=True) == json.dumps(y, sort_keys=True)


def same_stored(stored, new) -> bool:
    """Every value of ``stored`` (a results file's figures) is ``new``'s, recursively (:func:`same_json`); keys that
    only ``new`` has (a field a later version adds, e.g. a rod fit's ``at_bound``) are not compared."""
    if isinstance(stored, dict):
        return isinstance(new, dict) and all(k in new and same_stored(v, new[k]) for k, v in stored.items())
    if isinstance(stored, list):
        return isinstance(new, list) and len(stored) == len(new) and all(map(same_stored, stored, new))
    return same_json(stored, new)


def check_air_merge(stored: dict, run: dict) -> None:
    """Refuse (:class:`PPNNError`, one line) a merge into results of another configuration: each key of ``run``
    (protons, angles, pixels, seeds, ...) must have ``stored``'s value, and each of ``run["phantoms"]`` (name ->
    energy and field) ``stored["phantoms"]``'s."""
    want = {**{k: v for k, v in run.items() if k != "phantoms"},
            **{f"phantom {p}": v for p, v in run.get("phantoms", {}).items()}}
    have = {**stored, **{f"phantom {p}": v for p, v in stored.get("phantoms", {}).items()}}
    bad = [f"{k} {have.get(k)!r} (this run: {v!r})" for k, v in want.items() if not same_json(have.get(k), v)]
    if bad:
        raise PPNNError(f"air merge: the results file was run otherwise: {'; '.join(bad)}")


def merge_air_record(old: dict, new: dict, methods: list[str]) -> dict:
    """The stored record ``old`` of one seed and phantom with the keys of ``methods`` (:func:`air_method_keys`)
    taken from ``new`` (a record of the same seed and phantom), added or replacing ``old``'s, and ``merges``
    listing them with their times and, per other key ``new`` has (the true path's always), whether its stored
    figures are ``new``'s (:func:`same_stored`).  A true path whose stored figures or dose differ from ``new``'s
    (other protons) -> :class:`PPNNError`; ``old`` is not changed.  The true path's ``protons_missing_hull`` is
    left out of the comparison: the scan's count with the hull, None where the stored true path came from the
    no-hull run."""
    def truth(rec: dict) -> dict:
        return {k: v for k, v in rec["methods"][TRUE_PATH].items() if k != "protons_missing_hull"}

    if not (same_stored(truth(old), truth(new)) and same_json(new["dose_mean_mGy"], old["dose_mean_mGy"])):
        raise PPNNError("air merge: the true path's figures or dose differ from the results file's "
                        "(not the same protons); nothing merged")
    keys = air_method_keys(methods)
    merge = {"methods": keys, "wall_time_s": new["wall_time_s"], "times": new["times"],
             "recomputed_equal": {TRUE_PATH: True, **{k: same_stored(old["methods"][k], v)
                                                      for k, v in new["methods"].items()
                                                      if k in old["methods"] and k not in (*keys, TRUE_PATH)}}}
    return {**old, "methods": {**old["methods"], **{k: new["methods"][k] for k in keys}},
            "merges": [*old.get("merges", []), merge]}
