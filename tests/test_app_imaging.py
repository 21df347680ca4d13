"""The Imaging page under AppTest with tiny sizes, and its view helpers.

The page is a thin layer: ``ppnn.app.imaging_view`` calls ``ppnn.imaging`` and
``ppnn.analysis.imaging_figures``; ``ppnn.app.cached`` caches them on the widget values.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from ppnn.app import imaging_view, settings, state
from ppnn.core.errors import PPNNError
from ppnn.imaging.radiograph import read_radiograph

ROOT = Path(__file__).resolve().parents[1]
APP = str(ROOT / "app.py")
PAGE = "pages/12_Imaging.py"
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


@pytest.fixture(scope="module")
def app_env(tmp_path_factory):
    """Tiny environment: the Imaging page needs no track set, only models and a small proton default."""
    mp = pytest.MonkeyPatch()
    root = tmp_path_factory.mktemp("ppnn_imaging")
    for k, v in {"PPNN_APP_DATA_DIR": str(root / "tracks"), "PPNN_APP_MODEL_DIR": str(root / "models"),
                 "PPNN_APP_BENCH_DIR": str(root / "bench"), "PPNN_APP_IMAGING_PROTONS": "1500",
                 "PPNN_APP_DATASETS": "water200_full"}.items():
        mp.setenv(k, v)
    yield settings.AppSettings.from_env()
    mp.undo()


def _run(state_: dict | None = None):
    from streamlit.testing.v1 import AppTest

    at = AppTest.from_file(APP, default_timeout=240)
    at.session_state["g_dataset"] = None
    for k, v in (state_ or {}).items():
        at.session_state[k] = v
    at.switch_page(PAGE).run()
    return at


def _clean(at) -> None:
    assert not at.exception, [e.value for e in at.exception]
    assert not at.error, [e.value for e in at.error]


def test_imaging_is_registered():
    assert ("12_Imaging.py", "Imaging", None, "Figures") in state.PAGE_TABLE
    assert settings.AppSettings.from_env({"PPNN_APP_IMAGING_PROTONS": "2000"}).imaging_protons == 2000
    with pytest.raises(PPNNError, match="PPNN_APP_IMAGING_PROTONS"):
        settings.AppSettings.from_env({"PPNN_APP_IMAGING_PROTONS": "10"})


def test_radiograph_page_shows_images_profile_and_mtf(app_env):
    at = _run()
    _clean(at)
    assert at.session_state["imaging_protons"] == 1500  # the environment's default
    charts = [json.loads(c.proto.spec) for c in at.get("plotly_chart")]
    assert len(charts) >= 4, len(charts)  # images, difference, profile, MTF
    images = charts[0]
    assert [t["type"] for t in images["data"]] == ["heatmap"] * 4  # truth + SLP, MLP, PPNN
    assert images["layout"]["coloraxis"]["cmin"] < images["layout"]["coloraxis"]["cmax"]
    assert "MTF" in json.dumps(charts[3]["layout"])
    keys = {b.proto.id for b in at.get("download_button")}
    labels = {b.proto.label for b in at.get("download_button")}
    assert {"⬇ PNG", "⬇ CSV", "⬇ HDF5", "⬇ MetaImage"} <= labels, labels
    before = charts[2]
    assert not before["layout"]["title"]["text"].endswith("= -4.75 mm")
    at.slider(key="imaging_profile_mm").set_value(-4.75).run()
    _clean(at)
    after = json.loads(at.get("plotly_chart")[2].proto.spec)
    assert after["layout"]["title"]["text"] == "Profile along x at y = -4.75 mm"
    assert [t["name"] for t in after["data"]] == [t["name"] for t in before["data"]]  # truth and each method
    assert keys


def test_phantom_list_follows_the_mode_and_images_wait_for_compute(app_env):
    at = _run({"imaging_methods": ["slp"], "imaging_protons": 1000})
    _clean(at)
    assert at.selectbox(key="imaging_phantom").options == list(imaging_view.PHANTOMS_BY_MODE["radiograph"])
    title = json.loads(at.get("plotly_chart")[0].proto.spec)["layout"]["title"]["text"]
    assert title == "resolution_d100: radiograph (WEPL)"
    at.radio(key="imaging_mode").set_value("ct").run()
    _clean(at)
    # a newcomer's first CT is of the CTP404, not of the radiograph's bar pattern
    assert at.selectbox(key="imaging_phantom").value == "ctp404"
    assert at.selectbox(key="imaging_phantom").options[:3] == ["ctp404", "ctp404-air", "spiral-rods"]
    # the shown images stay those of the last Compute until the form is submitted
    assert json.loads(at.get("plotly_chart")[0].proto.spec)["layout"]["title"]["text"] == title


def test_ct_page_shows_rsp_table(app_env):
    at = _run({"imaging_mode": "ct", "imaging_phantom": "ctp404", "imaging_methods": ["slp", "mlp"],
               "imaging_protons": 2000, "imaging_angles": 4})
    _clean(at)
    charts = [json.loads(c.proto.spec) for c in at.get("plotly_chart")]
    assert len(charts) == 5, len(charts)  # images, difference, profile, MTF, RSP bars
    df = at.dataframe[0].value
    assert set(df["method"]) == {"slp", "mlp"} and len(df) == 16  # 8 inserts x 2 methods


def test_export_bytes_are_library_files(tmp_path):
    result = imaging_view.run_imaging("radiograph", "resolution_d50", ["slp"], 600, 50.0, 2, 3)
    data = imaging_view.export_bytes(result, "slp", "h5")
    assert data.startswith(HDF5_SIGNATURE)
    (tmp_path / "r.h5").write_bytes(data)
    rad = read_radiograph(tmp_path / "r.h5")
    np.testing.assert_array_equal(rad.counts, result["images"]["slp"].counts)
    assert rad.meta["seed"] == 3
    mha = imaging_view.export_bytes(result, "slp", "mha")
    header, _, raw = mha.partition(b"ElementDataFile = LOCAL\n")
    ny, nx = rad.wepl_mm.shape
    assert f"DimSize = {nx} {ny}".encode() in header and len(raw) == 4 * nx * ny
    np.testing.assert_array_equal(np.frombuffer(raw, "<f4").reshape(ny, nx), rad.wepl_mm.astype("<f4"))
    with pytest.raises(PPNNError, match="format"):
        imaging_view.export_bytes(result, "slp", "dcm")
    with h5py.File(tmp_path / "r.h5") as f:
        assert f.attrs["depth_mm"] == 50.0
