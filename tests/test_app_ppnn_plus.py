"""PPNN+ in the app: sidebar method, predicted sigma on the RMSE page, efficiency
curves, the track explorer's sigma band, and "unavailable" (not an exception) for a set without a model."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from ppnn.analysis.calibration_figures import sigma_summary
from ppnn.analysis.examples import add_sigma_band
from ppnn.analysis.filter_figures import efficiency_summary
from ppnn.app import settings, state

from test_app_pages import _assert_clean, _run, _spec, _texts  # the suite's AppTest helpers

PROTONS = 4000
PLUS = {"g_methods": ["mlp", "ppnn", "ppnn-plus"]}


@pytest.fixture(scope="module")
def app_env(tmp_path_factory):
    from appenv import prepare_app_env

    env = prepare_app_env(tmp_path_factory.mktemp("ppnn_app_plus"), protons=PROTONS, n_boot=8)
    mp = pytest.MonkeyPatch()
    for k, v in env.items():
        mp.setenv(k, v)
    yield settings.AppSettings.from_env()
    mp.undo()


def test_ppnn_plus_is_a_sidebar_method():
    assert "ppnn-plus" in state.METHODS and state.METHOD_LABELS["ppnn-plus"] == "PPNN+"


def test_rmse_page_shows_the_predicted_sigma_and_the_efficiency_curves(app_env):
    at = _run("3_RMSE_vs_depth.py", PLUS)
    _assert_clean(at)
    names = [str(t.get("name")) for t in json.loads(_spec(at))["data"]]
    assert any("PPNN+" in n and "predicted sigma" in n for n in names), names
    sig = [d.value for d in at.dataframe if "rms_sigma_over_rmse" in getattr(d.value, "columns", [])]
    assert sig, "no sigma summary table"
    # the shipped PPNN+ is calibrated: its rms predicted sigma is within 15 % of its RMSE on 4000 tracks
    assert 0.85 < float(sig[0]["rms_sigma_over_rmse"].iloc[0]) < 1.15
    at.toggle(key="rmse_show_sigma").set_value(False).run()
    _assert_clean(at)
    assert not any("predicted sigma" in str(t.get("name")) for t in json.loads(_spec(at))["data"])
    at.toggle(key="rmse_efficiency").set_value(True).run()
    _assert_clean(at)
    eff = [str(t.get("name")) for t in json.loads(_spec(at, 1))["data"]]
    assert any("PPNN+: own predicted uncertainty" in n for n in eff), eff
    assert any("MLP: k-sigma cut (core sigma)" in n for n in eff) and any("PPNN: k-sigma cut (rms" in n for n in eff)


def test_track_explorer_draws_the_ppnn_plus_band(app_env):
    at = _run("6_Track_explorer.py", {**PLUS, "drmse_tab": "Any track"})
    _assert_clean(at)
    charts = at.get("plotly_chart")
    track = json.loads(charts[len(charts) - 1].proto.spec)
    names = [str(t.get("name")) for t in track["data"]]
    assert "PPNN+ +-1 sigma" in names and "PPNN+" in names, names
    rmse_tables = [df.value for df in at.dataframe if "rmse_x_mm" in getattr(df.value, "columns", [])]
    assert rmse_tables and "ppnn-plus" in set(rmse_tables[0]["method"])


def test_a_set_without_a_ppnn_plus_model_says_so(app_env):
    """With the 230 MeV PPNN+ taken out of the model folder, the 230 MeV set says so in one line."""
    plus230 = app_env.model_dir / "ppnn-plus-water230-full"
    aside = app_env.model_dir.parent / "aside-ppnn-plus-water230-full"
    plus230.rename(aside)
    try:
        at = _run(None, PLUS)
        keys = at.selectbox(key="_w_g_dataset").options
        k230 = next(k for k in keys if "230" in str(k) and "slab" not in str(k))
        at = _run("3_RMSE_vs_depth.py", {**PLUS, "g_dataset": k230})
        _assert_clean(at)
        assert "PPNN+ not shown: no shipped PPNN+ model" in _texts(at)
        assert not any("PPNN+" in str(t.get("name")) for t in json.loads(_spec(at))["data"])
    finally:
        aside.rename(plus230)


def test_figure_helpers_are_checked_against_direct_numbers():
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=2)
    z = np.linspace(0, 200, 5)
    add_sigma_band(fig, z, np.array([0.0, 1.0, 2.0, 1.0, 0.0]), np.array([0.5, 1.0, 0.5]))
    band = fig.data[0]
    assert list(band.y[:5]) == [0.0, 1.5, 3.0, 1.5, 0.0] and list(band.y[5:]) == [0.0, 0.5, 1.0, 0.5, 0.0]
    df = pd.DataFrame({"method": "mlp", "filter": "core", "fraction_kept": [0.8, 0.9, 1.0],
                       "mean_rmse_mm": [0.3, 0.4, 0.8]})
    s = efficiency_summary(df, fractions=(0.95, 1.0, 0.5))
    assert s["95% kept (mm)"].iloc[0] == pytest.approx(0.6) and s["100% kept (mm)"].iloc[0] == 0.8
    assert np.isnan(s["50% kept (mm)"].iloc[0])
    sig = pd.DataFrame({"dataset": "d", "method": "ppnn-plus", "cut": "no cut", "k": np.nan, "z_mm": z,
                        "rmse_mm": [0, 1.0, 2.0, 1.0, 0], "rms_sigma_mm": [np.nan, 1.1, 2.2, 1.1, np.nan],
                        "mean_sigma_mm": [np.nan, 1.0, 2.0, 1.0, np.nan]})
    out = sigma_summary(sig)
    assert out["mean_rmse_mm"].iloc[0] == pytest.approx(4 / 3)  # interior planes only
    assert out["rms_sigma_over_rmse"].iloc[0] == pytest.approx(1.1)
