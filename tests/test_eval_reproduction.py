"""The reproduction of the study's claims on small synthetic sets, against direct numpy computations."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ppnn.analysis.report import ReportInputs, build_report, write_report
from ppnn.analysis.reproduction_table import (
    format_estimate,
    reproduction_figure,
    reproduction_markdown,
    reproduction_wide_table,
)
from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import ALL_CUT_DEFINITIONS, CutDefinition
from ppnn.eval.reproduction import (
    CLAIMS,
    REPRODUCTION_COLUMNS,
    most_likely_definition,
    reproduce,
    reproduction_table,
    speed_ratios,
)
from ppnn.io.trackset import write_trackset
from ppnn.reco.pipeline import reconstruct
from ppnn.reco.registry import make_estimator
from ppnn.sim.synthetic import make_synthetic_trackset

ROOT = Path(__file__).resolve().parents[1]
BENCH = {"n_tracks": 1000, "repeats": 3, "methods": {
    "mlp-reference": {"median_s": 7.0, "min_s": 6.0, "max_s": 8.0},
    "ppnn": {"median_s": 0.5, "min_s": 0.4, "max_s": 0.6},
    "mlp": {"median_s": 0.1, "min_s": 0.1, "max_s": 0.2},
    "ppnn-pwl": {"median_s": 0.2, "min_s": 0.2, "max_s": 0.25}}}
ROLES = {"em": "em", "full": "full", "water230": "full", "slab": "slab"}


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """EM-like (no kinks), full-like and slab-like (kinks) synthetic sets, 41 planes every 5 mm."""
    out = {"em": make_synthetic_trackset(3000, n_planes=41, seed=11),
           "full": make_synthetic_trackset(3000, n_planes=41, seed=12, nuclear_fraction=0.25),
           "slab": make_synthetic_trackset(3000, n_planes=41, seed=13, nuclear_fraction=0.35)}
    path = tmp_path_factory.mktemp("repro") / "full.h5"
    write_trackset(path, out["full"])
    return out, path


def _ests(ts):
    # "mlp" the MLP, "ppnn" a stand-in path estimator (CSP): the claims only need two methods
    return {"mlp": make_estimator("mlp", ts.z_mm, energy_MeV=200.0),
            "ppnn": make_estimator("csp", ts.z_mm, energy_MeV=200.0)}


@pytest.fixture(scope="module")
def rep(sets):
    ts, path = sets
    tracks = {"em": ts["em"], "full": path, "slab": ts["slab"]}  # the full set read from its file
    return reproduce(tracks, {k: _ests(ts[k]) for k in tracks}, BENCH, n_boot=24, seed=5, datasets=ROLES)


def _np_masks(ts, d: CutDefinition, k: float):
    """Kept x and y projections with mu, sigma computed here (rms: numpy; core: the fit's)."""
    from ppnn.core.gaussian import fit_gaussian

    e = np.asarray(ts.energy_out_MeV, np.float32).astype(np.float64)
    dth = (ts.theta_out_rad.astype(np.float64) - ts.theta_in_rad).astype(np.float32).astype(np.float64)
    dph = (ts.phi_out_rad.astype(np.float64) - ts.phi_in_rad).astype(np.float32).astype(np.float64)
    ok = {}
    for name, v in (("e", e), ("th", dth), ("ph", dph)):
        mu, s = (v.mean(), v.std(ddof=1)) if d.sigma == "rms" else (fit_gaussian(v).mu, fit_gaussian(v).sigma)
        ok[name] = np.abs(v - mu) <= k * s
    if d.variables == "study":
        return ok["e"] & ok["th"], ok["e"] & ok["ph"]
    return (ok["e"] & ok["th"] & ok["ph"],) * 2


def _np_mean_rmse(ts, est, kx, ky) -> np.ndarray:
    px, py = reconstruct(ts, est)
    sx, sy = (px - ts.x_mm) ** 2, (py - ts.y_mm) ** 2
    r = np.sqrt((sx[kx].sum(axis=0) + sy[ky].sum(axis=0)) / (kx.sum() + ky.sum()))
    return r


def _row(table, cid, key):
    r = table[(table["claim_id"] == cid) & (table["definition"] == key)]
    assert len(r) == 1, (cid, key)
    return r.iloc[0]


@pytest.mark.parametrize("d", ALL_CUT_DEFINITIONS, ids=lambda d: d.key)
def test_reproduction_numbers_match_numpy(sets, rep, d):
    ts, _ = sets
    t = rep.table
    kx, ky = _np_masks(ts["em"], d, 3.0)
    r = _row(t, "em_3sigma_omitted", d.key)
    assert r["value"] == pytest.approx(100 * (1 - (kx.sum() + ky.sum()) / 6000), abs=1e-9)
    assert r["ci_lo"] <= r["value"] <= r["ci_hi"]
    kx1, ky1 = _np_masks(ts["full"], d, 1.0)
    assert _row(t, "full_1sigma_lost", d.key)["value"] == pytest.approx(100 * (1 - (kx1.sum() + ky1.sum()) / 6000))
    full = {m: _np_mean_rmse(ts["full"], e, kx1, ky1)[1:-1].mean() for m, e in _ests(ts["full"]).items()}
    assert _row(t, "full_1sigma_comparable", d.key)["value"] == pytest.approx(full["ppnn"] / full["mlp"], rel=1e-9)
    kxe, kye = _np_masks(ts["em"], d, 2.0)
    kxf, kyf = _np_masks(ts["full"], d, 2.0)
    em2 = _np_mean_rmse(ts["em"], _ests(ts["em"])["ppnn"], kxe, kye)[1:-1].mean()
    full2 = _np_mean_rmse(ts["full"], _ests(ts["full"])["ppnn"], kxf, kyf)[1:-1].mean()
    r = _row(t, "ppnn_full_vs_em_2sigma", d.key)
    assert r["value"] == pytest.approx(100 * (full2 / em2 - 1), rel=1e-8) and r["ci_lo"] < r["value"] < r["ci_hi"]
    assert r["datasets"] == "full, em"
    # dtheta beyond the 1 sigma of its fit (rms: numpy standard deviation)
    dth = (ts["full"].theta_out_rad.astype(np.float64) - ts["full"].theta_in_rad).astype(np.float32)
    if d.sigma == "rms":
        s = float(np.std(dth.astype(np.float64), ddof=1))
        assert _row(t, "dtheta_1sigma", d.key)["value"] == pytest.approx(s, rel=1e-9)
        beyond = np.abs(dth - dth.astype(np.float64).mean()) > s
        assert _row(t, "dtheta_beyond_1sigma", d.key)["value"] == pytest.approx(100 * beyond.mean(), abs=1e-9)
    # the slab: reduction of "ppnn" over "mlp" at 150 mm and over 10-190 mm, no cut
    px = {m: reconstruct(ts["slab"], e) for m, e in _ests(ts["slab"]).items()}
    rm = {m: np.sqrt(0.5 * (((p[0] - ts["slab"].x_mm) ** 2).mean(0) + ((p[1] - ts["slab"].y_mm) ** 2).mean(0)))
          for m, p in px.items()}
    z = ts["slab"].z_mm
    j = int(np.flatnonzero(z == 150.0)[0])
    assert _row(t, "slab_reduction_150mm", d.key)["value"] == pytest.approx(100 * (1 - rm["ppnn"][j] / rm["mlp"][j]))
    sel = (z >= 10) & (z <= 190)
    assert _row(t, "slab_reduction_mean", d.key)["value"] == pytest.approx(
        100 * (1 - rm["ppnn"][sel] / rm["mlp"][sel]).mean())
    r = _row(t, "speed_ppnn_vs_mlp", d.key)
    assert (r["value"], r["ci_lo"], r["ci_hi"]) == pytest.approx((14.0, 10.0, 20.0))


def test_table_shape_verdict_and_text(rep):
    t = rep.table
    assert list(t.columns) == REPRODUCTION_COLUMNS
    assert set(t["definition"]) == {d.key for d in ALL_CUT_DEFINITIONS}
    assert list(dict.fromkeys(t["claim_id"])) == [c.id for c in CLAIMS]  # every claim, in the study's order
    # rms sigma keeps more of the kinked set at 1 sigma than the core fit
    assert _row(t, "full_1sigma_lost", "rms/all")["value"] < _row(t, "full_1sigma_lost", "core/all")["value"] - 5
    assert rep.best in rep.scores and rep.scores[rep.best] == min(rep.scores.values())
    assert CutDefinition.from_key(rep.best).label.split(" (")[0] in rep.sentence
    wide = reproduction_wide_table(t)
    assert list(wide.columns) == ["claim", "study", "core/all", "rms/all", "core/study", "rms/study", "data"]
    assert len(wide) == len(CLAIMS)
    md = reproduction_markdown(t, rep.sentence)
    assert md.count("\n|") == len(CLAIMS) + 1 and rep.sentence in md
    fig = reproduction_figure(t)
    assert len(fig.data) == 4 and all(len(tr.x) == sum(c.study_value is not None for c in CLAIMS) for tr in fig.data)
    assert format_estimate(1.234, 1.1, 1.3, "%") == "1.2 % [1.1, 1.3]" and format_estimate(math.nan, 0, 0, "%") == "n/a"
    js = json.dumps(rep.to_json_dict(), allow_nan=False)
    assert '"best_definition"' in js


def test_most_likely_definition_picks_the_definition_that_matches():
    rows = []
    for d in ALL_CUT_DEFINITIONS:
        for c in CLAIMS:
            if c.fraction:
                v = c.study_value * (1.02 if d.key == "rms/study" else 2.5)
                rows.append({"claim_id": c.id, "claim": c.claim, "study": c.study, "study_value": c.study_value,
                             "unit": c.unit, "definition": d.key, "value": v, "ci_lo": v, "ci_hi": v,
                             "datasets": "x", "note": ""})
    best, sentence, scores = most_likely_definition(pd.DataFrame(rows, columns=REPRODUCTION_COLUMNS))
    assert best == "rms/study" and scores["rms/study"] == pytest.approx(math.log(1.02))
    assert "rms sigma, study variables" in sentence and "24 %" in sentence
    none, why, _ = most_likely_definition(pd.DataFrame(columns=REPRODUCTION_COLUMNS))
    assert none is None and "cannot be decided" in why


def test_speed_ratios_and_bad_bench():
    assert speed_ratios(None) == {}
    r = speed_ratios(BENCH)
    assert r["speed_fastest"][:3] == pytest.approx((0.5, 0.1 / 0.25, 0.2 / 0.2))
    with pytest.raises(PPNNError, match="methods"):
        speed_ratios({"n_tracks": 3})
    assert "speed_ppnn_vs_mlp" not in speed_ratios({"methods": {"ppnn": BENCH["methods"]["ppnn"]}})


def test_reproduction_table_leaves_out_missing_sets(rep):
    only_em = {"em": rep.summaries["em"]}
    t = reproduction_table(only_em, None, datasets=ROLES)
    assert set(t["claim_id"]) == {"em_3sigma_omitted"}
    assert len(reproduction_table({}, None)) == 0


def test_report_carries_the_reproduction_table(rep, tmp_path):
    inputs = ReportInputs(reproduction=rep.summaries, reproduction_bench=BENCH, em_dataset="em",
                          full_dataset="full", water230_dataset="full", slab_dataset="slab")
    res = build_report(inputs)
    assert "tab-reproduction" in {it.figure_id for it in res.items}
    assert res.key_numbers["reproduction"]["sentence"] == rep.sentence
    write_report(res, tmp_path / "rep", formats=())
    index = (tmp_path / "rep" / "index.md").read_text()
    assert rep.sentence in index and "core/study" in index
    assert (tmp_path / "rep" / "tab-reproduction-summary.csv").is_file()


def test_readme_section_is_replaced_between_markers(rep):
    spec = importlib.util.spec_from_file_location("repro_script", ROOT / "scripts" / "write_reproduction.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    result = rep.to_json_dict()
    result["meta"].update({"inputs": {"em": {"n_tracks": 3000, "model": "stand-in"}}, "bench": "test"})
    text = f"# T\n\nbefore\n{mod.BEGIN}\nold text\n{mod.END}\nafter\n"
    new = mod.replace_section(text, mod.readme_section(result))
    assert new.startswith("# T\n\nbefore\n") and new.endswith(f"{mod.END}\nafter\n") and "old text" not in new
    assert rep.sentence in new and mod.replace_section(new, "x\n").count(mod.BEGIN) == 1
    with pytest.raises(PPNNError, match="expected one"):
        mod.replace_section("no markers", "x")
