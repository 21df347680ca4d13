"""The Dose page under AppTest (results file absent, present, a tiny new run) and its view helpers
(ppnn.app.dose_view): the page shows the file's numbers, the filters select rows, bad input is one line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from dosefix import results

from appenv import assert_clean, run_page

from ppnn.analysis.dose_study import SHIPPED_DOSE_RESULTS, write_dose_results
from ppnn.app import dose_view, settings, state
from ppnn.core.errors import PPNNError

ROOT = Path(__file__).resolve().parents[1]
PAGE = "pages/15_Dose.py"


@pytest.fixture(scope="module")
def dose_file(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("ppnn_dose") / "dose.json"


@pytest.fixture(scope="module")
def app_env(tmp_path_factory, dose_file):
    """Tiny environment: the Dose page needs no track set; its results file is ``dose_file`` (absent at first)."""
    mp = pytest.MonkeyPatch()
    root = dose_file.parent
    for k, v in {"PPNN_APP_DATA_DIR": str(root / "tracks"), "PPNN_APP_MODEL_DIR": str(root / "models"),
                 "PPNN_APP_BENCH_DIR": str(root / "bench"), "PPNN_APP_DATASETS": "water200_full",
                 "PPNN_APP_DOSE_RESULTS": str(dose_file)}.items():
        mp.setenv(k, v)
    yield settings.AppSettings.from_env()
    mp.undo()



def test_registered_and_settings(tmp_path):
    assert ("15_Dose.py", "Dose", None, "Figures") in state.PAGE_TABLE
    assert dose_view.results_path(settings.AppSettings.from_env({})) == SHIPPED_DOSE_RESULTS
    s = settings.AppSettings.from_env({"PPNN_APP_DOSE_RESULTS": str(tmp_path / "d.json")})
    assert dose_view.results_path(s) == tmp_path / "d.json"


def test_request_adds_the_reference_and_names_bad_fields():
    r = dose_view.DoseRequest("ctp404", ("ppnn",), ("none",), 20_000, 1, 2.0, 8)
    assert r.methods == ("mlp", "ppnn") and r.policies == ("sigma-3", "none")
    for kw, field in (({"protons": 5}, "protons"), ({"seeds": 4}, "seeds"), ({"pixel_mm": 0.1}, "pixel"),
                      ({"angles": 1}, "angles"), ({"methods": ("xyz",)}, "methods"), ({"phantom": "water"}, "phantom")):
        args = {"phantom": "ctp404", "methods": ("mlp",), "policies": ("none",), "protons": 20_000, "seeds": 1,
                "pixel_mm": 1.0, "angles": 8} | kw
        with pytest.raises(PPNNError, match=field):
            dose_view.DoseRequest(**args)


def test_range_options_cover_every_dose():
    res = results()
    grid = dose_view.range_options(res)
    assert grid[0] == 0.1 and grid[-1] == 50.0  # curves 0.1-0.8 mGy, needed doses up to 23.5 mGy
    assert all(b > a for a, b in zip(grid, grid[1:]))
    assert dose_view.run_caption(res).startswith("3 seed(s) (1, 2, 3) of ctp404: 800,000 protons, 8 angles")


def test_page_without_results_offers_a_new_run(app_env, dose_file):
    dose_file.unlink(missing_ok=True)
    at = run_page(PAGE)
    assert_clean(at)
    assert any("No benchmark results at" in i.value for i in at.info)
    assert not at.get("plotly_chart")
    assert at.get("form") or any(b.proto.label == "Run" for b in at.button)


def test_page_shows_the_files_numbers_and_filters(app_env, dose_file):
    res = results()
    write_dose_results(dose_file, res)
    at = run_page(PAGE)
    assert_clean(at)
    assert res["answer"] in [i.value for i in at.info]
    specs = [json.loads(c.proto.spec) for c in at.get("plotly_chart")]
    assert len(specs) == 2
    names = {t["name"] for t in specs[0]["data"]}
    assert "PPNN x sigma-3" in names and "true path x none" in names
    table = at.dataframe[0].value
    assert len(table) == 6
    row = next(r for r in res["summary"]["rows"] if r["method"] == "ppnn" and r["policy"] == "sigma-3")
    got = table[(table["method"] == "ppnn") & (table["policy"] == "sigma-3")]["dose_needed_mGy"].iloc[0]
    assert got == row["dose_needed_mGy"]["mean"]
    at.multiselect(key="dose_methods").set_value(["ppnn"]).run()
    at.multiselect(key="dose_policies").set_value(["none"]).run()
    assert_clean(at)
    assert list(zip(at.dataframe[0].value["method"], at.dataframe[0].value["policy"])) == [("ppnn", "none")]
    at.select_slider(key="dose_range").set_value((0.2, 0.5)).run()
    assert_clean(at)
    fig = json.loads(at.get("plotly_chart")[0].proto.spec)
    xs = [x for t in fig["data"] for x in (t.get("x") or [])]
    assert xs and all(0.2 <= x <= 0.5 for x in xs if isinstance(x, (int, float)))
    assert fig["layout"]["xaxis"]["range"] == pytest.approx([math.log10(0.2), math.log10(0.5)])


def test_page_new_run_tiny(app_env, dose_file):
    """A tiny new run (20 000 protons, 8 angles, 2 mm pixels; the reference MLP x sigma-3 added) is
    shown like the file, with the results file absent."""
    dose_file.unlink(missing_ok=True)
    at = run_page(PAGE, {"dose_protons": 20_000, "dose_angles": 8, "dose_pixel_mm": 2.0, "dose_run_methods": ["true"],
               "dose_run_policies": ["none"]})
    assert_clean(at)
    at.button(key="FormSubmitter:dose_form-Run").click().run()
    assert_clean(at)
    assert at.radio(key="dose_source").value == "new"
    assert len(at.get("plotly_chart")) == 2
    table = at.dataframe[0].value
    assert sorted(zip(table["method"], table["policy"])) == [("mlp", "none"), ("mlp", "sigma-3"), ("true", "none"),
                                                             ("true", "sigma-3")]
    assert any(c.value.startswith("1 seed(s) (1) of ctp404: 20,000 protons, 8 angles, 2.0 mm pixels")
               for c in at.caption)
