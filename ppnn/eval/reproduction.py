"""The study's quantitative claims beside this project's numbers, under the four cut definitions.

The study (Ackernley, Casse, Cristoforetti, "Proton path reconstruction for pCT using Neural
Networks", section "Results")
quotes numbers that depend on how its sigma cut was made, which it does not
define: the fraction of paths a 3 sigma cut omits on EM data (about 1 %), the
fraction a 1 sigma cut on energy and angle loses on full physics (about 24 %,
after which PPNN and MLP are comparable), PPNN's RMSE on full physics relative
to EM after 3 and 2 sigma cuts (about 26 % and 20 % larger, the 2 sigma cut
discarding about 8 %), the fraction of tracks beyond the 1 sigma cut in dtheta
(35 %, the cut at 0.075 rad; almost 50 % with dphi too); and numbers that do not
(the slab phantom's RMSE reduction, about 25 % near 150 mm and over 10 % on
average, without cuts; PPNN 16 times faster than the optimised MLP).

Pure functions, three steps:

1. :func:`summarise_evaluation` - the few numbers of one :class:`~ppnn.eval.evaluation.Evaluation`
   (one data set, one cut definition) the claims need, each with its paired
   bootstrap replicates (the evaluation's Poisson weights);
2. :func:`reproduction_table` - one row per (claim, cut definition): the study's
   value beside ours with its percentile interval, from the summaries of the data
   sets and a benchmark result (``ppnn bench`` JSON, ``bench/results/*.json``);
3. :func:`most_likely_definition` - which definition reproduces the study's cut
   fractions best (mean |log(ours / study)| over them) and a sentence saying so.

:func:`reproduce` runs the evaluations (:func:`ppnn.eval.evaluation.evaluate_cut_definitions`,
one reconstruction per data set for all four definitions) and the three steps.
Fractions are in percent of the x and y projections (the study counts two
paths per proton), RMSE in mm, times in s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ppnn.core import study
from ppnn.core.errors import PPNNError
from ppnn.core.jsonable import to_jsonable
from ppnn.eval.cuts import ALL_CUT_DEFINITIONS, CutDefinition
from ppnn.eval.binned_sums import bootstrap_weights
from ppnn.eval.evaluation import Evaluation, evaluate_cut_definitions
from ppnn.eval.stats import percentile_ci
from ppnn.io.trackset import open_trackset
from ppnn.nn.shipped import select_shipped_model
from ppnn.reco.registry import estimator_for_tracks
from ppnn.sim.datasets import ensure_dataset

__all__ = [
    "Claim",
    "CLAIMS",
    "REPRODUCTION_COLUMNS",
    "DATASETS",
    "CutSummary",
    "summarise_evaluation",
    "speed_ratios",
    "reproduction_table",
    "most_likely_definition",
    "Reproduction",
    "reproduce",
    "default_inputs",
]

#: data set roles -> default data set names (ppnn.sim.datasets)
DATASETS: dict[str, str] = {"em": "water200_em", "full": "water200_full", "water230": "water230_full",
                            "slab": "slab230_full"}
#: the cuts summarised (None: no cut)
_KS: tuple[float | None, ...] = (None, 1.0, 2.0, 3.0)
#: depth of the slab claim "around 150 mm", mm; depth range of the mean reduction, mm (as scripts/quality.py)
Z_REF_MM = 150.0
DEPTH_RANGE_MM = (10.0, 190.0)


@dataclass(frozen=True)
class Claim:
    """One quantitative claim of the study.

    Attributes
    ----------
    id : short name
    claim : what the study says (plain text, its words where possible)
    study : the study's number as quoted (text)
    study_value : that number (None for a qualitative claim), in ``unit``
    unit : ``"%"``, ``"ratio"``, ``"rad"`` or ``"x"`` (a speed ratio)
    where : section of the study
    cut_dependent : whether the number depends on the cut definition
    fraction : whether it is a fraction kept or cut (used to pick the definition)
    short : a few words naming it in a sentence
    """

    id: str
    claim: str
    study: str
    study_value: float | None
    unit: str
    where: str
    cut_dependent: bool = True
    fraction: bool = False
    short: str = ""


#: the claims, in the order of the table
CLAIMS: tuple[Claim, ...] = (
    Claim("em_3sigma_omitted", "EM: a 3 sigma cut on the angles and energy omits about 1 % of the paths",
          "~1 %", 1.0, "%", "sec:rmse", fraction=True, short="EM at 3 sigma"),
    Claim("full_1sigma_lost", "Full physics: a 1 sigma cut (energy and angle) loses about 24 % of the tracks",
          "~24 %", 24.0, "%", "sec:rmse", fraction=True, short="full physics at 1 sigma"),
    Claim("full_1sigma_comparable", "Full physics: only with the 1 sigma cut do PPNN and MLP become comparable "
          "(PPNN / MLP mean RMSE)", "comparable (~1)", 1.0, "ratio", "sec:rmse", short="PPNN/MLP at 1 sigma"),
    Claim("ppnn_full_vs_em_3sigma", "3 sigma cuts: PPNN's RMSE is about 26 % larger on full physics than on EM",
          "~26 %", 26.0, "%", "sec:rmse", short="PPNN full/EM excess at 3 sigma"),
    Claim("ppnn_full_vs_em_2sigma", "2 sigma cuts: the discrepancy decreases to about 20 %",
          "~20 %", 20.0, "%", "sec:rmse", short="PPNN full/EM excess at 2 sigma"),
    Claim("full_2sigma_discarded", "Full physics: the 2 sigma cut discards about 8 % of the tracks",
          "~8 %", 8.0, "%", "sec:rmse", fraction=True, short="full physics at 2 sigma"),
    Claim("dtheta_1sigma", "Full physics: the 1 sigma cut in dtheta lies at about 0.075 rad (sigma of dtheta)",
          "0.075 rad", 0.075, "rad", "sec:error_func_of_deviations", short="sigma of dtheta"),
    Claim("dtheta_beyond_1sigma", "Full physics: for 35 % of the tracks dtheta is beyond the 1 sigma cut",
          "35 %", 35.0, "%", "sec:error_func_of_deviations", short="dtheta beyond 1 sigma"),
    Claim("angles_beyond_1sigma", "Full physics: the 1 sigma cut in dtheta and dphi removes almost 50 % of "
          "the tracks", "almost 50 %", 50.0, "%", "sec:error_func_of_deviations",
          short="dtheta or dphi beyond 1 sigma"),
    Claim("slab_reduction_150mm", "Slab phantom, 230 MeV, no cut: PPNN reduces the RMSE by about 25 % "
          "around 150 mm", "~25 %", 25.0, "%", "sec:inhomo", cut_dependent=False,
          short="slab reduction at 150 mm"),
    Claim("slab_reduction_mean", "Slab phantom, 230 MeV, no cut: on average the reduction exceeds 10 % "
          "(10-190 mm)", "> 10 %", 10.0, "%", "sec:inhomo", cut_dependent=False, short="slab mean reduction"),
    Claim("slab_reduction_mean_3sigma", "Slab phantom: the familiar 3 sigma cuts decrease the reduction "
          "(mean, 10-190 mm)", "smaller than without cut", None, "%", "sec:inhomo",
          short="slab mean reduction at 3 sigma"),
    Claim("speed_ppnn_vs_mlp", f"PPNN is sixteen times faster than the optimised MLP ({study.PPNN_TIME_s} s vs "
          f"{study.MLP_OPTIMISED_TIME_s} s for 1.6 M tracks): mlp-reference / ppnn (torch)",
          f"16x ({study.MLP_OPTIMISED_TIME_s} / {study.PPNN_TIME_s} = "
          f"{study.MLP_OPTIMISED_TIME_s / study.PPNN_TIME_s:.1f})",
          study.MLP_OPTIMISED_TIME_s / study.PPNN_TIME_s, "x",
          study.TIMING_SECTION, cut_dependent=False, short="speed, numpy MLP / torch PPNN"),
    Claim("speed_fastest", "The same ratio for the fastest implementations here: mlp / ppnn-pwl",
          "(not in the study)", None, "x", "sec:times", cut_dependent=False, short="speed, fastest MLP / PPNN"),
)
_CLAIM = {c.id: c for c in CLAIMS}

#: columns of :func:`reproduction_table`
REPRODUCTION_COLUMNS: list[str] = ["claim_id", "claim", "study", "study_value", "unit", "definition",
                                   "value", "ci_lo", "ci_hi", "datasets", "note"]


@dataclass(frozen=True)
class CutSummary:
    """The numbers of one evaluation (data set, cut definition) the claims use.

    Attributes
    ----------
    dataset : data set name
    definition : cut definition key (``"core/all"`` ...)
    n_tracks, n_boot, ci : sizes and interval level
    values : ``{name: float}``; names ``fraction_kept@K``, ``mean_rmse/M@K``,
        ``reduction_at_150mm@K``, ``reduction_mean@K`` (K = ``none``, ``1``, ``2``,
        ``3``; M a method), ``dtheta_beyond_1sigma``, ``angles_beyond_1sigma``
        (fractions, 0-1), ``dtheta_sigma_rad``
    replicates : ``{name: (B,) float64}`` paired bootstrap replicates of ``values``
        (``dtheta_sigma_rad``: the fit's 95 % interval as two values)
    fits : ``{variable: fit dict}`` of the cut
    """

    dataset: str
    definition: str
    n_tracks: int
    n_boot: int
    ci: float
    values: dict[str, float]
    replicates: dict[str, np.ndarray] = field(default_factory=dict)
    fits: dict[str, dict] = field(default_factory=dict)

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able dict (replicates dropped: the intervals are in the table)."""
        return to_jsonable({"dataset": self.dataset, "definition": self.definition, "n_tracks": self.n_tracks,
                            "n_boot": self.n_boot, "ci": self.ci, "values": self.values, "fits": self.fits})


def _k_name(k: float | None) -> str:
    return "none" if k is None else f"{float(k):g}"


def _weighted_fractions(ev: Evaluation, flags: Sequence[np.ndarray], block: int = 65_536) -> list[np.ndarray]:
    """(B,) bootstrap replicates of the mean of each boolean (N,) flag, the evaluation's weights."""
    n, b = ev.n_tracks, ev.n_boot
    if b == 0:
        return [np.zeros(0) for _ in flags]
    sums = [np.zeros(b) for _ in flags]
    total = np.zeros(b)
    for s in range(0, n, block):
        e = min(n, s + block)
        w = bootstrap_weights(ev.seed, s, e, b).astype(np.float64)  # (B, c)
        total += w.sum(axis=1)
        for acc, f in zip(sums, flags):
            acc += w @ f[s:e].astype(np.float64)
    return [acc / total for acc in sums]


def summarise_evaluation(ev: Evaluation, *, methods: tuple[str, str] = ("mlp", "ppnn"),
                         ks: Sequence[float | None] = _KS, z_ref_mm: float = Z_REF_MM,
                         depth_range_mm: tuple[float, float] = DEPTH_RANGE_MM) -> CutSummary:
    """The claims' numbers of one evaluation (see :class:`CutSummary`).

    Parameters
    ----------
    ev : an evaluation holding ``methods`` (reference first: MLP, then PPNN)
    ks : cuts (None: no cut)
    z_ref_mm : depth of the reduction "around 150 mm", mm (nearest plane)
    depth_range_mm : depths of the mean reduction, mm (inclusive)

    Returns
    -------
    CutSummary
    """
    ref, new = methods
    missing = [m for m in methods if m not in ev.methods]
    if missing:
        raise PPNNError(f"reproduction: data set {ev.dataset!r} lacks method(s) {missing} (has {list(ev.methods)})")
    z = ev.z_mm
    inner = slice(1, -1) if z.size > 2 else slice(None)
    depth = (z >= depth_range_mm[0]) & (z <= depth_range_mm[1])
    j_ref = int(np.argmin(np.abs(z - z_ref_mm)))
    values: dict[str, float] = {}
    reps: dict[str, np.ndarray] = {}
    for k in ks:
        kn = _k_name(k)
        values[f"fraction_kept@{kn}"] = ev.fraction_kept(k)
        reps[f"fraction_kept@{kn}"] = ev.fraction_kept_replicates(k)
        curves = {m: ev.rmse_curve(m, k) for m in methods}
        for m, (r, _, _, rp) in curves.items():
            values[f"mean_rmse/{m}@{kn}"] = float(r[inner].mean())
            reps[f"mean_rmse/{m}@{kn}"] = rp[:, inner].mean(axis=1)
        (ra, _, _, pa), (rb, _, _, pb) = curves[ref], curves[new]
        with np.errstate(invalid="ignore", divide="ignore"):
            values[f"reduction_at_150mm@{kn}"] = float(100 * (1 - rb[j_ref] / ra[j_ref]))
            reps[f"reduction_at_150mm@{kn}"] = 100 * (1 - pb[:, j_ref] / pa[:, j_ref])
            values[f"reduction_mean@{kn}"] = float(100 * (1 - rb[depth] / ra[depth]).mean())
            reps[f"reduction_mean@{kn}"] = 100 * (1 - pb[:, depth] / pa[:, depth]).mean(axis=1)
    f_th, f_ph = ev.fits["dtheta_rad"], ev.fits["dphi_rad"]
    d_th = np.asarray(ev.deviations["dtheta_rad"], np.float64)
    d_ph = np.asarray(ev.deviations["dphi_rad"], np.float64)
    beyond_th = np.abs(d_th - f_th.mu) > f_th.sigma
    beyond_any = beyond_th | (np.abs(d_ph - f_ph.mu) > f_ph.sigma)
    values["dtheta_beyond_1sigma"] = float(beyond_th.mean())
    values["angles_beyond_1sigma"] = float(beyond_any.mean())
    reps["dtheta_beyond_1sigma"], reps["angles_beyond_1sigma"] = _weighted_fractions(ev, (beyond_th, beyond_any))
    values["dtheta_sigma_rad"] = float(f_th.sigma)
    half = 1.959963984540054 * float(f_th.sigma_err)  # 97.5 % normal quantile x the fit's standard error
    reps["dtheta_sigma_rad"] = np.array([f_th.sigma - half, f_th.sigma + half])
    return CutSummary(dataset=ev.dataset, definition=ev.cut.key, n_tracks=ev.n_tracks, n_boot=ev.n_boot,
                      ci=ev.ci, values=values, replicates=reps,
                      fits={v: f.to_json_dict() for v, f in ev.fits.items()})


def speed_ratios(bench: Mapping[str, Any] | None) -> dict[str, tuple[float, float, float, str]]:
    """The speed claims from a benchmark result: ``{claim id: (ratio, low, high, note)}``.

    ``ratio`` is the ratio of median times; ``low``/``high`` the ratio of the extreme
    repeats (slowest numerator over fastest denominator and vice versa).  A method
    missing from ``bench`` leaves its claim out.
    """
    if not bench:
        return {}
    methods = bench.get("methods")
    if not isinstance(methods, Mapping):
        raise PPNNError("reproduction: the benchmark result has no 'methods' mapping")
    n = bench.get("n_tracks")
    out = {}
    for cid, (num, den) in {"speed_ppnn_vs_mlp": ("mlp-reference", "ppnn"),
                            "speed_fastest": ("mlp", "ppnn-pwl")}.items():
        a, b = methods.get(num), methods.get(den)
        if not isinstance(a, Mapping) or not isinstance(b, Mapping):
            continue
        try:
            ratio = float(a["median_s"]) / float(b["median_s"])
            lo, hi = float(a["min_s"]) / float(b["max_s"]), float(a["max_s"]) / float(b["min_s"])
        except (KeyError, TypeError, ZeroDivisionError) as exc:
            raise PPNNError(f"reproduction: benchmark method {num!r} or {den!r} lacks times ({exc})") from None
        note = (f"{num} {float(a['median_s']):.3g} s / {den} {float(b['median_s']):.3g} s (medians of "
                f"{bench.get('repeats', '?')} repeats, {n} tracks, one projection; interval: extreme repeats; "
                f"{bench.get('cpu_model', 'this machine')}, {bench.get('threads', '?')} threads)")
        out[cid] = (ratio, lo, hi, note)
    return out


def _estimate(value: float, reps: np.ndarray, ci: float, scale: float = 1.0) -> tuple[float, float, float]:
    reps = np.asarray(reps, dtype=np.float64)
    if reps.size < 2 or not np.isfinite(reps).any():
        return scale * value, math.nan, math.nan
    lo, hi = percentile_ci(reps, ci)
    return scale * value, scale * float(lo), scale * float(hi)


def reproduction_table(summaries: Mapping[str, Mapping[str, CutSummary]], bench: Mapping[str, Any] | None = None,
                       *, datasets: Mapping[str, str] | None = None, ci: float = 0.95,
                       definitions: Sequence[CutDefinition] = ALL_CUT_DEFINITIONS) -> pd.DataFrame:
    """One row per (claim, cut definition): the study's number beside ours with its interval.

    Parameters
    ----------
    summaries : ``{dataset: {definition key: CutSummary}}`` (:func:`summarise_evaluation`)
    bench : benchmark result (``ppnn bench`` JSON) for the speed claims, or None
    datasets : role -> data set name (default :data:`DATASETS`: em, full, water230, slab)
    ci : level of the percentile intervals
    definitions : the cut definitions (columns of the displayed table)

    Returns
    -------
    DataFrame with :data:`REPRODUCTION_COLUMNS`; a claim whose data set is missing is
    left out; cut-independent claims have the same numbers in every definition's row.
    Intervals: paired Poisson bootstrap (ratios of two data sets: their replicates
    taken pairwise, the sets being independent), the fit's standard error for the
    sigma of dtheta, the extreme repeats for the speed ratios.
    """
    roles = dict(DATASETS if datasets is None else datasets)
    rows: list[dict] = []

    def get(role: str, d: CutDefinition) -> CutSummary | None:
        return summaries.get(roles.get(role, ""), {}).get(d.key)

    def add(cid: str, d: CutDefinition, est: tuple[float, float, float], used: Sequence[str], note: str = "") -> None:
        c = _CLAIM[cid]
        rows.append({"claim_id": cid, "claim": c.claim, "study": c.study, "study_value": c.study_value,
                     "unit": c.unit, "definition": d.key, "value": est[0], "ci_lo": est[1], "ci_hi": est[2],
                     "datasets": ", ".join(used), "note": note})

    def one(cid: str, role: str, name: str, scale: float, d: CutDefinition, note: str = "",
            complement: bool = False) -> None:
        s = get(role, d)
        if s is None or name not in s.values:
            return
        v, r = s.values[name], s.replicates.get(name, np.zeros(0))
        if complement:
            v, r = 1.0 - v, 1.0 - np.asarray(r)
        if name == "dtheta_sigma_rad":  # the fit's interval, not replicates
            add(cid, d, (v, float(r[0]), float(r[1])), [s.dataset], note)
            return
        add(cid, d, _estimate(v, r, ci, scale), [s.dataset], note)

    def ratio(cid: str, role_a: str, name_a: str, role_b: str, name_b: str, d: CutDefinition,
              percent_larger: bool) -> None:
        a, b = get(role_a, d), get(role_b, d)
        if a is None or b is None or name_a not in a.values or name_b not in b.values:
            return
        v = a.values[name_a] / b.values[name_b]
        ra, rb = a.replicates.get(name_a, np.zeros(0)), b.replicates.get(name_b, np.zeros(0))
        r = ra / rb if ra.size == rb.size and ra.size else np.zeros(0)
        if percent_larger:
            v, r = 100 * (v - 1), 100 * (r - 1)
        used = [a.dataset] if a.dataset == b.dataset else [a.dataset, b.dataset]
        add(cid, d, _estimate(v, r, ci), used)

    speed = speed_ratios(bench)
    for d in definitions:
        one("em_3sigma_omitted", "em", "fraction_kept@3", 100.0, d, complement=True)
        one("full_1sigma_lost", "full", "fraction_kept@1", 100.0, d, complement=True)
        ratio("full_1sigma_comparable", "full", "mean_rmse/ppnn@1", "full", "mean_rmse/mlp@1", d, False)
        ratio("ppnn_full_vs_em_3sigma", "full", "mean_rmse/ppnn@3", "em", "mean_rmse/ppnn@3", d, True)
        ratio("ppnn_full_vs_em_2sigma", "full", "mean_rmse/ppnn@2", "em", "mean_rmse/ppnn@2", d, True)
        one("full_2sigma_discarded", "full", "fraction_kept@2", 100.0, d, complement=True)
        one("dtheta_1sigma", "full", "dtheta_sigma_rad", 1.0, d, note="interval: the fit's standard error")
        one("dtheta_beyond_1sigma", "full", "dtheta_beyond_1sigma", 100.0, d)
        one("angles_beyond_1sigma", "full", "angles_beyond_1sigma", 100.0, d)
        one("slab_reduction_150mm", "slab", "reduction_at_150mm@none", 1.0, d)
        one("slab_reduction_mean", "slab", "reduction_mean@none", 1.0, d)
        one("slab_reduction_mean_3sigma", "slab", "reduction_mean@3", 1.0, d)
        for cid, (v, lo, hi, note) in speed.items():
            add(cid, d, (v, lo, hi), ["benchmark"], note)
    order = {c.id: i for i, c in enumerate(CLAIMS)}
    df = pd.DataFrame(rows, columns=REPRODUCTION_COLUMNS)
    if len(df):
        df = df.sort_values("claim_id", key=lambda s: s.map(order), kind="stable").reset_index(drop=True)
    return df


def _fmt(value: float, unit: str) -> str:
    return f"{value:.3g} {unit}" if unit in ("%", "rad") else f"{value:.3g}"


def most_likely_definition(table: pd.DataFrame) -> tuple[str | None, str, dict[str, float]]:
    """The cut definition whose cut fractions are closest to the study's, and why.

    The score of a definition is the mean over the fraction claims (3 sigma on EM,
    1 and 2 sigma on full physics: the numbers that say most directly how the cut
    was made) of ``|ln(ours / study)|``; the smallest wins.  The sentence then says
    which of the other cut-dependent numbers agree (are closest under the same sigma)
    and which do not.

    Returns
    -------
    (definition key or None, sentence, {definition key: score})
    """
    frac = [c.id for c in CLAIMS if c.fraction]
    t = table[table["claim_id"].isin(frac)]
    scores: dict[str, float] = {}
    for key, g in t.groupby("definition", sort=False):
        v, s = g["value"].to_numpy(float), g["study_value"].to_numpy(float)
        ok = (v > 0) & (s > 0)
        if ok.sum() == len(frac):
            scores[str(key)] = float(np.mean(np.abs(np.log(v[ok] / s[ok]))))
    if not scores:
        return None, "Which cut definition the study used cannot be decided: the cut fractions are missing.", {}
    best = min(scores, key=scores.get)
    d = CutDefinition.from_key(best)

    def value(cid: str, key: str) -> float:
        r = table[(table["claim_id"] == cid) & (table["definition"] == key)]
        return math.nan if not len(r) else float(r["value"].iloc[0])

    ours = " / ".join(f"{value(c, best):.3g} %" for c in frac)
    study = " / ".join(f"{_CLAIM[c].study_value:g} %" for c in frac)
    others = ", ".join(f"{k} {v:.2f}" for k, v in sorted(scores.items(), key=lambda kv: kv[1]) if k != best)
    sentence = (f"The study most likely used the {d.label} cut: the fractions it cuts here "
                f"({', '.join(_CLAIM[c].short for c in frac)}: {ours}) are the closest of the four definitions "
                f"to the study's {study} (mean |ln(ours/study)| {scores[best]:.2f}, against {others}).")
    # the other cut-dependent numbers: closest under the same sigma, or not
    agree, disagree = [], []
    for c in CLAIMS:
        if c.fraction or not c.cut_dependent or not c.study_value or c.unit == "ratio":
            continue
        vals = {k: value(c.id, k) for k in scores}
        vals = {k: v for k, v in vals.items() if v > 0}
        if not vals:
            continue
        near = min(vals, key=lambda k: abs(math.log(vals[k] / c.study_value)))
        if near.split("/")[0] == d.sigma:
            agree.append(f"{c.short} {_fmt(vals[best], c.unit)} (study {c.study})")
        else:
            disagree.append(f"{c.short} (study {c.study}): {_fmt(vals[near], c.unit)} under {near} against "
                            f"{_fmt(vals[best], c.unit)} under {best}")
    if agree:
        sentence += f" The {d.sigma} sigma also comes closest for " + "; ".join(agree) + "."
    if disagree:
        sentence += (" Not every number fits one definition: " + "; ".join(disagree)
                     + " - the study's cut numbers are not all from one consistent definition of sigma.")
    return best, sentence, scores


@dataclass
class Reproduction:
    """Result of :func:`reproduce`: summaries, the table, the verdict and the provenance."""

    summaries: dict[str, dict[str, CutSummary]]
    table: pd.DataFrame
    best: str | None
    sentence: str
    scores: dict[str, float]
    evaluations: dict[str, dict[CutDefinition, Evaluation]] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able: rows, verdict, summaries, provenance."""
        rows = self.table.to_dict(orient="records")
        return to_jsonable({"rows": rows, "best_definition": self.best, "sentence": self.sentence,
                            "scores": self.scores, "summaries": {d: {k: s.to_json_dict() for k, s in v.items()}
                                                                 for d, v in self.summaries.items()},
                            "meta": self.meta})


def reproduce(tracks: Mapping[str, Any], estimators: Mapping[str, Mapping[str, Any]],
              bench: Mapping[str, Any] | None = None, *, n_boot: int = 64, seed: int = 0, ci: float = 0.95,
              definitions: Sequence[CutDefinition] = ALL_CUT_DEFINITIONS, keep: CutDefinition | None = None,
              datasets: Mapping[str, str] | None = None, chunk: int = 20_000,
              progress: Callable[[str, int, int], None] | None = None) -> Reproduction:
    """Evaluate each data set under every cut definition and build the reproduction table.

    Parameters
    ----------
    tracks : ``{dataset: TrackSet | reader | path}``
    estimators : ``{dataset: {"mlp": ..., "ppnn": ...}}`` (other methods are evaluated too)
    bench : benchmark result for the speed claims (or None)
    n_boot, seed, ci : bootstrap (the evaluation's)
    definitions : cut definitions
    keep : one definition whose evaluations are returned in ``evaluations`` (the
        others are summarised and dropped, to bound memory)
    datasets : role -> data set name (default :data:`DATASETS`)
    progress : ``callback(dataset, done, total)``

    Returns
    -------
    Reproduction
    """
    summaries: dict[str, dict[str, CutSummary]] = {}
    kept: dict[str, dict[CutDefinition, Evaluation]] = {}
    for name, ts in tracks.items():
        ests = estimators.get(name)
        if not ests:
            raise PPNNError(f"reproduction: no estimators for data set {name!r}")
        cb = None if progress is None else (lambda done, total, name=name: progress(name, done, total))
        evs = evaluate_cut_definitions(ts, ests, definitions, dataset=name, seed=seed, n_boot=n_boot, ci=ci,
                                       chunk=chunk, progress=cb)
        summaries[name] = {d.key: summarise_evaluation(ev) for d, ev in evs.items()}
        if keep is not None and keep in evs:
            kept[name] = {keep: evs[keep]}
        del evs
    table = reproduction_table(summaries, bench, datasets=datasets, ci=ci, definitions=definitions)
    best, sentence, scores = most_likely_definition(table)
    meta = {"n_boot": int(n_boot), "seed": int(seed), "ci": float(ci),
            "definitions": [d.key for d in definitions],
            "datasets": {name: next(iter(s.values())).n_tracks for name, s in summaries.items() if s},
            "z_ref_mm": Z_REF_MM, "depth_range_mm": list(DEPTH_RANGE_MM)}
    return Reproduction(summaries=summaries, table=table, best=best, sentence=sentence, scores=scores,
                        evaluations=kept, meta=meta)


def default_inputs(data_dir: str = "data/tracks", *, n_protons: int | None = None, models_dir: str | None = None,
                   datasets: Mapping[str, str] | None = None, methods: Sequence[str] = ("mlp", "ppnn"),
                   progress: bool | Callable[[int, int], None] | None = None
                   ) -> tuple[dict[str, str], dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
    """The default data sets (:func:`ppnn.sim.datasets.ensure_dataset`: simulated when missing
    or stale) and their estimators: the MLP by the library's calibration policy, the PPNN the
    shipped model of the study's pairing (:func:`ppnn.nn.shipped.select_shipped_model` with
    ``pairing="study"``: the study evaluates its QGSP_BIC-trained network on the EM set too, and its
    water-trained 230 MeV network on the slab phantom).

    Returns
    -------
    (paths, estimators, provenance) : ``{dataset: path}``, ``{dataset: {method: estimator}}``,
    ``{dataset: {"n_tracks", "model", "mlp_calibration"}}``
    """
    paths: dict[str, str] = {}
    ests: dict[str, dict[str, Any]] = {}
    prov: dict[str, dict[str, Any]] = {}
    for name in (DATASETS if datasets is None else datasets).values():
        path = ensure_dataset(name, data_dir, progress, n_protons=n_protons)
        with open_trackset(path) as r:
            model = select_shipped_model(energy_MeV=r.meta.energy_MeV, z_mm=r.z_mm, phantom=r.meta.phantom,
                                         physics=r.meta.physics, models_dir=models_dir, pairing="study")
            built = {m: estimator_for_tracks(m, r, model=model if m.startswith("ppnn") else None)
                     for m in methods}
            prov[name] = {"n_tracks": int(r.n_tracks), "model": model.name,
                          "mlp_calibration": built["mlp"][1] if "mlp" in built else None,
                          "physics": r.meta.physics, "seed": r.meta.seed}
        paths[name] = str(path)
        ests[name] = {m: e for m, (e, _) in built.items()}
    return paths, ests, prov
