"""Figures and tables of the equal-dose study (ppnn.analysis.dose_figures) against the summary's numbers,
on synthetic results (tests/dosefix.py): three seeds (finite CIs) and one seed (no CI)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from dosefix import results

from ppnn.analysis import dose_figures as df_
from ppnn.analysis.dose_study import read_dose_results, write_dose_results
from ppnn.analysis.figure_views import FIGURE_VIEWS
from ppnn.analysis.style import method_label
from ppnn.core.errors import PPNNError


@pytest.fixture(scope="module")
def res3() -> dict:
    return results((1, 2, 3))


@pytest.fixture(scope="module")
def res1(tmp_path_factory) -> dict:
    """One seed, through the file (non-finite numbers are null there)."""
    path = tmp_path_factory.mktemp("dose") / "dose.json"
    write_dose_results(path, results((1,)))
    return read_dose_results(path)


def _row(summary: dict, method: str, policy: str) -> dict:
    return next(r for r in summary["rows"] if r["method"] == method and r["policy"] == policy)


def _traces(fig, suffix: str = "") -> dict:
    return {t.name: t for t in fig.data if t.name and t.name.endswith(suffix)}


def test_curve_traces_are_the_files_numbers(res3):
    s = res3["summary"]
    fig = df_.dose_curve_figure(s)
    lines = {n: t for n, t in _traces(fig).items() if " x " in n and not n.endswith(("CI", "dose"))}
    assert len(lines) == len(s["rows"]) == 6
    for r in s["rows"]:
        t = lines[f"{method_label(r['method'])} x {r['policy']}"]
        np.testing.assert_array_equal(t.x, r["curve"]["dose_mGy"])
        np.testing.assert_array_equal(t.y, [e["mean"] for e in r["curve"]["noise_percent"]])
    assert fig.layout.xaxis.type == "log" and fig.layout.yaxis.type == "log"
    hline = [sh for sh in fig.layout.shapes if sh.y0 == sh.y1]
    assert [sh.y0 for sh in hline] == [s["target_noise_percent"]]


def test_band_bounds_are_the_ci95(res3):
    s = res3["summary"]
    bands = _traces(df_.dose_curve_figure(s), " 95 % CI")
    assert len(bands) == 6
    r = _row(s, "ppnn", "sigma-3")
    t = bands["PPNN x sigma-3 95 % CI"]
    lo = [e["ci95"][0] for e in r["curve"]["noise_percent"]]
    hi = [e["ci95"][1] for e in r["curve"]["noise_percent"]]
    n = len(lo)
    np.testing.assert_array_equal(t.y[:n], hi)
    np.testing.assert_array_equal(t.y[n:][::-1], lo)
    np.testing.assert_array_equal(t.x[:n], r["curve"]["dose_mGy"])
    assert all(a < m < b for a, m, b in zip(lo, [e["mean"] for e in r["curve"]["noise_percent"]], hi))


def test_one_seed_has_no_band_and_no_error_bars(res1):
    fig = df_.dose_curve_figure(res1["summary"])
    assert not _traces(fig, " 95 % CI")
    needed = _traces(fig, ": needed dose")
    assert needed and all(t.error_x.array is None for t in needed.values())
    t = df_.dose_table(res1["summary"])
    assert t["dose_needed_ci_low_mGy"].isna().all() and t["dose_change_ci_high_percent"].isna().all()


def test_needed_dose_markers(res3):
    s = res3["summary"]
    needed = _traces(df_.dose_curve_figure(s), ": needed dose")
    # the MLP without cuts cannot reach MTF10 5 lp/cm: no marker
    assert "MLP x none: needed dose" not in needed and len(needed) == 5
    for r in s["rows"]:
        if not r["reachable"]:
            continue
        t = needed[f"{method_label(r['method'])} x {r['policy']}: needed dose"]
        m, (lo, hi) = r["dose_needed_mGy"]["mean"], r["dose_needed_mGy"]["ci95"]
        assert tuple(t.x) == (m,) and tuple(t.y) == (s["target_noise_percent"],)
        assert t.error_x.array[0] == pytest.approx(hi - m) and t.error_x.arrayminus[0] == pytest.approx(m - lo)
        assert t.marker.symbol == ("diamond-open" if r["extrapolated"] else "diamond")
    assert not _row(s, "true", "sigma-3")["extrapolated"] and _row(s, "mlp", "sigma-3")["extrapolated"]


def test_table_numbers_are_the_summarys(res3):
    s = res3["summary"]
    t = df_.dose_table(s)
    assert list(zip(t["method"], t["policy"])) == [(r["method"], r["policy"]) for r in s["rows"]]
    for (_, line), r in zip(t.iterrows(), s["rows"]):
        d = r["dose_needed_mGy"]
        if r["reachable"]:
            assert (line["dose_needed_mGy"], line["dose_needed_ci_low_mGy"], line["dose_needed_ci_high_mGy"]) == (
                d["mean"], *d["ci95"])
        else:
            assert math.isnan(line["dose_needed_mGy"]) and line["flags"] == "not reachable"
        assert line["mtf10_lp_cm"] == r["mtf10_lp_cm"]["mean"]
        assert line["kept_fraction"] == r["kept_fraction"]["mean"] == pytest.approx(0.8)
        assert line["mean_abs_rsp_error_percent"] == r["mean_abs_rsp_error_percent"]["mean"] == pytest.approx(0.32)
        assert line["smoothing_mm"] == r["smoothing_mm"]["mean"]
        assert ("extrapolated" in line["flags"]) == r["extrapolated"]
    # the change against the reference, from the per-seed doses (paired by seed), independently
    ref = _row(s, "mlp", "sigma-3")["dose_needed_mGy"]["values"]
    ppnn = _row(s, "ppnn", "sigma-3")["dose_needed_mGy"]["values"]
    line = t[(t["method"] == "ppnn") & (t["policy"] == "sigma-3")].iloc[0]
    assert line["dose_change_percent"] == pytest.approx(np.mean([100 * (a / b - 1) for a, b in zip(ppnn, ref)]))
    assert line["dose_change_ci_low_percent"] < line["dose_change_percent"] < line["dose_change_ci_high_percent"]
    assert t.loc[t["method"] == "true", "flags"].str.endswith("not realistic").all()


@pytest.mark.parametrize("methods, policies", [(["ppnn"], None), (None, ["none"]), (["mlp", "true"], ["sigma-3"]),
                                               ([], None)])
def test_filters_select_exactly_those_rows(res3, methods, policies):
    s = res3["summary"]
    want = [(r["method"], r["policy"]) for r in s["rows"] if (methods is None or r["method"] in methods)
            and (policies is None or r["policy"] in policies)]
    t = df_.dose_table(s, methods, policies)
    assert list(zip(t["method"], t["policy"])) == want
    c = df_.dose_curve_table(s, methods, policies)
    assert sorted(set(zip(c["method"], c["policy"]))) == sorted(want)
    names = {t.name for t in df_.dose_curve_figure(s, methods, policies).data}
    assert names == {f"{method_label(m)} x {p}" + x for m, p in want for x in ("", " 95 % CI", ": needed dose")
                     if not (x == ": needed dose" and not _row(s, m, p)["reachable"])}
    bars = df_.mtf10_figure(s, methods, policies).data
    assert sorted((b.name, x) for b in bars for x in b.x) == sorted((p, method_label(m)) for m, p in want)


def test_dose_range_limits_points_and_axis(res3):
    s = res3["summary"]
    rng = (0.15, 0.5)
    c = df_.dose_curve_table(s, dose_range_mGy=rng)
    assert sorted(set(c["protons"])) == [200_000, 400_000]  # 0.2 and 0.4 mGy of 0.1 ... 0.8
    fig = df_.dose_curve_figure(s, dose_range_mGy=rng)
    assert tuple(fig.layout.xaxis.range) == pytest.approx((math.log10(0.15), math.log10(0.5)))
    needed = _traces(fig, ": needed dose")
    assert set(needed) == {"true path x sigma-3: needed dose"}  # 0.29 mGy; the others need more than 0.5
    assert all(rng[0] <= x <= rng[1] for t in fig.data for x in t.x)


def test_mtf10_bars_are_the_native_mtf10(res3):
    s = res3["summary"]
    fig = df_.mtf10_figure(s)
    for b in fig.data:
        for x, y, up, down in zip(b.x, b.y, b.error_y.array, b.error_y.arrayminus):
            r = next(r for r in s["rows"] if r["policy"] == b.name and method_label(r["method"]) == x)
            m, (lo, hi) = r["mtf10_lp_cm"]["mean"], r["mtf10_lp_cm"]["ci95"]
            assert y == m and up == pytest.approx(hi - m) and down == pytest.approx(m - lo)
    assert [sh.y0 for sh in fig.layout.shapes] == [s["target_mtf10_lp_cm"]]


def test_dose_view_and_bad_input(res3):
    v = FIGURE_VIEWS["dose"](res3, ["ppnn"], ["sigma-3"])
    assert list(v.table["method"].unique()) == ["ppnn"] and len(v.table) == 4
    want = _row(res3["summary"], "ppnn", "sigma-3")["dose_needed_mGy"]["mean"]
    assert v.summary["dose_needed_mGy"].tolist() == [want]
    assert v.note == res3["answer"]
    with pytest.raises(PPNNError, match="no rows"):
        df_.dose_table({"target_noise_percent": 1.0})
