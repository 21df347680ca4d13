"""The Scanner page under AppTest with tiny sizes, and its view helpers.

The page is a thin layer: ``ppnn.app.scanner_view`` builds the scanner (``ppnn.sim.scanner``),
simulates (``ppnn.sim.transport``) and tabulates (``ppnn.analysis.scanner_figures``); ``ppnn.app.cached``
caches them on the widget values.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from appenv import run_page

from ppnn.app import scanner_view, state
from ppnn.core.errors import PPNNError
from ppnn.nn.shipped import SHIPPED_MODELS_DIR
from ppnn.sim.scanner import load_scanner

ROOT = Path(__file__).resolve().parents[1]
PAGE = "pages/13_Scanner.py"


@pytest.fixture(scope="module")
def app_env(tmp_path_factory):
    """The page needs no track set, only the shipped models."""
    mp = pytest.MonkeyPatch()
    root = tmp_path_factory.mktemp("ppnn_scanner")
    for k, v in {"PPNN_APP_DATA_DIR": str(root / "tracks"), "PPNN_APP_MODEL_DIR": str(root / "models"),
                 "PPNN_APP_BENCH_DIR": str(root / "bench"), "PPNN_APP_N_BOOT": "4",
                 "PPNN_APP_DATASETS": "water200_full"}.items():
        mp.setenv(k, v)
    yield
    mp.undo()


def _charts(at) -> list[dict]:
    return [json.loads(c.proto.spec) for c in at.get("plotly_chart")]


def test_scanner_page_is_registered():
    assert ("13_Scanner.py", "Scanner", None, "Figures") in state.PAGE_TABLE
    assert (ROOT / "pages" / "13_Scanner.py").is_file()


def test_edit_defaults_rebuild_the_shipped_scanner():
    """Editing without a change gives the shipped scanner's planes, detector and beam back."""
    base = load_scanner("silicon-strip")
    sc = scanner_view.build_scanner("silicon-strip", scanner_view.edit_defaults("silicon-strip"))
    assert sc.name == "silicon-strip (edited)" and sc.gap == base.gap == "air"
    for a, b in zip(sc.upstream + sc.downstream, base.upstream + base.downstream, strict=True):
        assert a.distance_mm == b.distance_mm and a.sigma_p_mm == b.sigma_p_mm and a.material == b.material
        assert a.thickness_mm == pytest.approx(b.thickness_mm, rel=1e-12)
    assert sc.energy_detector == base.energy_detector and sc.beam is None
    assert scanner_view.build_scanner("thick-tracker") == load_scanner("thick-tracker")
    t = scanner_view.scanner_table(sc)
    assert t["z_mm"].tolist() == [-150.0, -50.0, 250.0, 350.0]
    assert t["x_over_X0"].to_numpy() == pytest.approx(0.8 / 93.7, rel=2e-3)  # X0(Si) = 93.7 mm (PDG)


@pytest.mark.parametrize(("edit", "message"), [
    (dict(beam_kind="cone", source_distance_mm=0.0), "cone beam needs source_distance_mm > 0"),
    (dict(beam_kind="parallel", field_mm=0.0), "parallel beam needs field_x_mm > 0"),
    (dict(x_over_X0_percent=60.0), "x_over_X0 must be <= 0.5"),
    (dict(pair_spacing_mm=0.0), "pair spacing must be > 0 mm"),
    (dict(inner_distance_mm=0.0), "distance_mm must be > 0"),
])
def test_invalid_edits_give_one_line(edit, message):
    with pytest.raises(PPNNError, match=message) as err:
        scanner_view.build_scanner("silicon-strip", dataclasses.replace(scanner_view.ScannerEdit(), **edit))
    assert "\n" not in str(err.value)


def test_beam_edits_reach_the_scanner():
    cone = scanner_view.build_scanner("ideal", scanner_view.ScannerEdit(beam_kind="cone", field_mm=80.0))
    assert (cone.beam.kind, cone.beam.source_distance_mm, cone.beam.field_x_mm) == ("cone", 2000.0, 80.0)
    pencil = scanner_view.build_scanner("ideal", scanner_view.ScannerEdit(divergence_mrad=5.0))
    assert pencil.beam.kind == "pencil" and pencil.beam.divergence_sigma_rad == pytest.approx(0.005)
    scanned = scanner_view.build_scanner("ideal", scanner_view.ScannerEdit(beam_kind="scanned", field_mm=40.0,
                                                                           spot_spacing_mm=20.0))
    assert scanned.beam.spots_mm().shape == (9, 2)  # a 3 x 3 grid over 40 mm at 20 mm pitch


def test_sweep_view_filters_the_table():
    df, note = scanner_view.sweep_table()
    assert "scanner_sweeps.csv" in note
    view = scanner_view.sweep_view(df, "sigma_p_mm", "entry_rmse_mm", "3 sigma")
    fig, sub = view.figure, view.table
    assert set(sub["parameter"]) == {"sigma_p_mm"} and set(sub["cut"]) == {"3 sigma"}
    tracker = sub[sub["method"] == "mlp-tracker"].sort_values("value")
    trace = next(t for t in fig.data if t.name == "MLP with tracker errors")
    assert np.allclose(trace.y, tracker["entry_rmse_mm"]) and np.allclose(trace.x, tracker["value"])
    with pytest.raises(PPNNError, match="sweep metric"):
        scanner_view.sweep_view(df, "sigma_p_mm", "median", "3 sigma")


def test_scanner_page_figures_and_the_error_line(app_env):
    at = run_page(PAGE, {"scanner_protons": 2500, "scanner_methods": ["mlp-meas", "mlp-tracker", "ppnn-study",
                                                            "ppnn-plus-measured"]})
    assert not at.exception, [e.value for e in at.exception]
    assert not at.error, [e.value for e in at.error]
    charts = _charts(at)
    assert len(charts) == 4, len(charts)  # RMSE vs depth, degradation, sweep, divergence
    names = {t.get("name") for t in charts[0]["data"]}
    assert any("MLP with tracker errors" in str(n) for n in names), names
    assert {"PPNN trained on ideal data", "MLP with tracker errors"} <= {t.get("name") for t in charts[1]["data"]}
    if (SHIPPED_MODELS_DIR / "ppnn-plus-water200-full-silicon-strip").is_dir():  # the shipped PPNN+ of the scanner
        assert any("PPNN+ trained on the scanner" in str(n) for n in names), names
    # an invalid edit: one error line naming the parameter, no figure of a stale scanner
    at.toggle(key="scanner_edit").set_value(True).run()
    at.selectbox(key="scanner_beam_kind").set_value("cone")
    at.number_input(key="scanner_source_distance_mm").set_value(0.0)
    at.button(key="FormSubmitter:scanner_form-Simulate").click().run()
    assert not at.exception, [e.value for e in at.exception]
    assert len(at.error) == 1 and "source_distance_mm" in at.error[0].value, [e.value for e in at.error]
    assert "\n" not in at.error[0].value
