"""The objects-in-air benchmark's records (ppnn.analysis.air_study): keys, the merge of a later run, summary, goals."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from scipy import stats

from ppnn.analysis.air_study import (
    air_goals, air_method_keys, air_summary, check_air_merge, merge_air_record, same_json,
)  # fmt: skip
from ppnn.core.errors import PPNNError


def _rec(err: dict[str, float], dose: float = 0.25, missing: int | None = None) -> dict:
    """A ctp404-air record: per method key its mean |RSP error| and one insert."""
    return {"dose_mean_mGy": dose, "wall_time_s": {"known": 1.0}, "times": {"known": {}},
            "methods": {m: {"protons_kept": 100, "protons_missing_hull": missing if m == "true" else None,
                            "mean_abs_rsp_error_percent": e, "inserts": [{"insert": "LDPE", "error_percent": -e}]}
                        for m, e in err.items()}}


def test_method_keys_leave_out_the_learned_path_without_the_hull() -> None:
    assert air_method_keys(["slp", "mlp", "ppnn-plus"]) == ["slp", "mlp", "slp+hull", "mlp+hull", "ppnn-plus+hull"]
    assert air_method_keys(["ppnn-plus"]) == ["ppnn-plus+hull"]


def test_merge_adds_the_new_keys_and_refuses_other_protons() -> None:
    old = _rec({"true": 0.2, "mlp": 0.3, "mlp+hull": 0.25})
    frozen = copy.deepcopy(old)
    # the new run: the same true path (its hull count differs: the stored one came from the no-hull run)
    new = _rec({"true": 0.2, "mlp+hull": 0.26, "ppnn-plus+hull": 0.18}, missing=7)
    merged = merge_air_record(old, new, ["ppnn-plus"])
    assert same_json(old, frozen)  # the stored record is not changed
    assert list(merged["methods"]) == ["true", "mlp", "mlp+hull", "ppnn-plus+hull"]
    assert merged["methods"]["ppnn-plus+hull"]["mean_abs_rsp_error_percent"] == 0.18
    assert merged["methods"]["mlp+hull"]["mean_abs_rsp_error_percent"] == 0.25  # recomputed: compared, not merged
    assert merged["merges"][-1]["recomputed_equal"] == {"true": True, "mlp+hull": False}
    assert merged["merges"][-1]["methods"] == ["ppnn-plus+hull"]
    for bad in (_rec({"true": 0.2000001, "ppnn-plus+hull": 0.18}), _rec({"true": 0.2, "ppnn-plus+hull": 0.18}, 0.26)):
        with pytest.raises(PPNNError, match="not the same protons"):
            merge_air_record(old, bad, ["ppnn-plus"])
    # a field that a later version adds (a rod fit's at_bound) is not compared; a stored one that is missing is
    newer = copy.deepcopy(new)
    newer["methods"]["true"]["inserts"][0]["at_bound"] = False
    assert merge_air_record(old, newer, ["ppnn-plus"])["merges"][-1]["recomputed_equal"]["true"]
    del newer["methods"]["true"]["inserts"][0]["error_percent"]
    with pytest.raises(PPNNError, match="not the same protons"):
        merge_air_record(old, newer, ["ppnn-plus"])


def test_merge_check_names_each_setting_that_differs() -> None:
    stored = {"protons": 1_000_000, "angles": 180, "pixel_mm": 0.5, "seeds": [1, 2, 3],
              "phantoms": {"ctp404-air": {"energy_MeV": 200.0, "field_half_mm": 80.0}}}
    check_air_merge(stored, dict(stored))
    with pytest.raises(PPNNError, match=r"protons 1000000 \(this run: 100000\); seeds \[1, 2, 3\]"):
        check_air_merge(stored, {**stored, "protons": 100_000, "seeds": [1, 2]})
    with pytest.raises(PPNNError, match="phantom ctp404-air"):
        check_air_merge(stored, {**stored, "phantoms": {"ctp404-air": {"energy_MeV": 200.0, "field_half_mm": 90.0}}})
    with pytest.raises(PPNNError, match="phantom spiral-rods None"):
        check_air_merge(stored, {**stored, "phantoms": {"spiral-rods": {"energy_MeV": 200.0, "field_half_mm": 110.0}}})


def test_summary_of_a_key_over_the_seeds_that_have_it() -> None:
    per_seed = {"1": {"ctp404-air": _rec({"true": 0.2, "ppnn-plus+hull": 0.10})},
                "2": {"ctp404-air": _rec({"true": 0.3, "ppnn-plus+hull": 0.14})},
                "3": {"ctp404-air": _rec({"true": 0.4})}}
    s = air_summary(per_seed)["ctp404-air"]["methods"]
    v = np.array([0.10, 0.14])
    half = stats.t.ppf(0.975, 1) * v.std(ddof=1) / math.sqrt(2)  # independent t interval
    assert s["ppnn-plus+hull"]["seeds"] == 2 and s["true"]["seeds"] == 3
    assert s["ppnn-plus+hull"]["mean_abs_rsp_error_percent"]["ci95"] == pytest.approx([0.12 - half, 0.12 + half])
    assert s["true"]["insert_error_percent"]["LDPE"]["mean"] == pytest.approx(-0.3)


def test_summary_pairs_the_learned_paths_rod_median_with_the_mlps() -> None:
    def rec(mlp: list[float], learned: list[float]) -> dict:
        fits = [{"rod": f"{i:02d}", "r_axis_mm": 4.0 * i, "sigma_mm": 0.5, "center_shift_mm": 0.0}
                for i in range(len(mlp))]
        return {"methods": {k: {"rods": [{**f, "mtf10_lp_cm": v} for f, v in zip(fits, vals)]}
                            for k, vals in (("mlp+hull", mlp), ("ppnn-plus+hull", learned))}}

    per_seed = {"1": {"spiral-rods": rec([6.0, 7.0, 9.0], [6.5, 7.5, 8.0])},  # medians 7.0 and 7.5
                "2": {"spiral-rods": rec([8.0, 8.0, 9.0], [8.2, 9.9, 9.0])}}  # medians 8.0 and 9.0
    s = air_summary(per_seed)["spiral-rods"]["methods"]
    assert s["ppnn-plus+hull"]["minus_mlp_median_mtf10_lp_cm"]["values"] == pytest.approx([0.5, 1.0])
    assert s["ppnn-plus+hull"]["median_mtf10_lp_cm"]["mean"] == pytest.approx(8.25)
    assert "minus_mlp_median_mtf10_lp_cm" not in s["mlp+hull"]


def _ci(mean: float, half: float) -> dict:
    return {"mean": mean, "ci95": [mean - half, mean + half]}


def test_goals_at_the_ci_bounds_name_the_rods_where_the_learned_path_is_sharper() -> None:
    def rods(mtf: list[float], half: float) -> list[dict]:
        return [{"rod": f"{i:02d}", "r_axis_mm": 4.0 * i, "mtf10_lp_cm": _ci(m, half)} for i, m in enumerate(mtf)]

    ins = {"mean_abs_rsp_error_percent": _ci(0.3, 0.25)}  # upper bound 0.55
    summary = {"ctp404-air": {"methods": {"mlp+hull": {"mean_abs_rsp_error_percent": _ci(0.2, 0.2)},
                                          "ppnn-plus+hull": ins}},
               "spiral-rods": {"methods": {
                   "true": {"median_mtf10_lp_cm": _ci(10.0, 1.0)},
                   "mlp+hull": {"rods": rods([7.0, 7.0, 9.0], 0.5), "median_mtf10_lp_cm": _ci(7.0, 0.5)},
                   "ppnn-plus+hull": {"rods": rods([7.2, 8.0, 7.0], 0.4), "median_mtf10_lp_cm": _ci(7.2, 0.4)}}}}
    g = air_goals(summary)
    assert g["ctp404-air_mlp+hull_rsp_error_upper_bound_le_0_5"] and g["upper_bound_percent"] == pytest.approx(0.4)
    assert not g["ctp404-air_ppnn-plus+hull_rsp_error_upper_bound_le_0_5"]
    assert g["ppnn-plus+hull_upper_bound_percent"] == pytest.approx(0.55)
    # rod 1: 8.0 - 0.4 = 7.6 > 7.5 (above); rod 0 overlaps; rod 2: the MLP's above; the medians overlap
    assert g["spiral-rods_ppnn-plus+hull_above_at_r_axis_mm"] == [4.0]
    assert g["spiral-rods_ppnn-plus+hull_below_at_r_axis_mm"] == [8.0]
    assert g["spiral-rods_ppnn-plus+hull_mtf10_above_mlp+hull"]
    assert not g["spiral-rods_ppnn-plus+hull_median_mtf10_above_mlp+hull"]
    assert g["spiral-rods_true_median_mtf10_lp_cm"]["mean"] == 10.0
    summary["spiral-rods"]["methods"]["ppnn-plus+hull"]["rods"][1]["mtf10_lp_cm"] = _ci(7.8, 0.4)  # 7.4: overlaps
    assert not air_goals(summary)["spiral-rods_ppnn-plus+hull_mtf10_above_mlp+hull"]
