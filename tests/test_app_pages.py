"""The Streamlit app: every page under AppTest on small default data, plus its helpers.

The app reads ``PPNN_APP_*`` environment variables (see ``docs/app.md``): here the
default data sets are simulated with ``PPNN_APP_PROTONS`` primaries into a
temporary folder, and the models folder is a temporary copy of the shipped
models (or, where none is shipped yet, tiny models trained in the fixture), so
no test writes into ``data/``.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ppnn.analysis import sampling
from ppnn.app import discovery, evalmerge, figure_basket, settings, state, uploads
from ppnn.core.errors import ModelError, PPNNError, TrackSetError

ROOT = Path(__file__).resolve().parents[1]
APP = str(ROOT / "app.py")
PROTONS = 4000
PAGES = sorted((p.name for p in (ROOT / "pages").glob("*.py")), key=lambda n: int(n.split("_")[0]))
HOME = "0_Home.py"


# ------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="session")
def app_env(tmp_path_factory):
    """Environment of the app under test: small default data, temporary data and model folders."""
    from appenv import prepare_app_env

    env = prepare_app_env(tmp_path_factory.mktemp("ppnn_app"), protons=PROTONS, n_boot=8)
    mp = pytest.MonkeyPatch()
    for k, v in env.items():
        mp.setenv(k, v)
    yield settings.AppSettings.from_env()
    mp.undo()


def _run(page: str | None = None, state_: dict | None = None, timeout: float = 240):
    from streamlit.testing.v1 import AppTest

    at = AppTest.from_file(APP, default_timeout=timeout)
    for k, v in (state_ or {}).items():
        at.session_state[k] = v
    at.run()
    if page:
        at.switch_page(f"pages/{page}").run()
    return at


def _assert_clean(at) -> None:
    assert not at.exception, [e.value for e in at.exception]
    assert not at.error, [e.value for e in at.error]


def _spec(at, i: int = 0) -> str:
    charts = at.get("plotly_chart")
    assert len(charts) > i, f"expected at least {i + 1} plotly charts, found {len(charts)}"
    return charts[i].proto.spec


def _fig(at, i: int = 0) -> dict:
    return json.loads(_spec(at, i))


def _names(at, i: int = 0) -> list[str]:
    """Trace names of chart ``i`` (the RMSE curves' and bands' labels carry data set, method and cut)."""
    return [str(t.get("name")) for t in _fig(at, i)["data"]]


def _texts(at) -> str:
    return "\n".join(str(e.value) for kind in ("markdown", "caption", "info", "warning", "success")
                     for e in getattr(at, kind))


# ------------------------------------------------------------------------------------------ every page
# 14_Cluster_run: a figure once a job ran; 15_Dose: once a results file exists (tests/test_app_dose.py)
FIGURE_PAGES = [p for p in PAGES if not p.startswith(("1_", "2_", "11_", "14_", "15_"))]


def test_navigation_lists_every_page():
    """app.py declares the navigation from state.PAGE_TABLE: every file in pages/ is in it."""
    assert sorted(f for f, *_ in state.PAGE_TABLE) == sorted(PAGES)
    assert state.PAGE_TABLE[0][0] == HOME


def test_home_renders_rmse_figure(app_env):
    at = _run()
    _assert_clean(at)
    fig = json.loads(_spec(at))
    assert fig["data"], "the home figure has no traces"
    assert "RMSE" in json.dumps(fig["layout"])
    labels = [b.proto.label for b in at.get("download_button")]
    assert {"⬇ PNG", "⬇ SVG", "⬇ PDF", "⬇ CSV"} <= set(labels)
    assert any("figures (zip)" in lab for lab in labels), labels  # already on the first run


@pytest.mark.parametrize("page_file", PAGES)
def test_page_runs_without_exception(app_env, page_file):
    page = page_file
    at = _run(page)
    _assert_clean(at)
    if page in FIGURE_PAGES:
        assert at.get("plotly_chart"), f"{page} shows no figure"
        assert at.get("download_button"), f"{page} offers no export"


def test_cut_change_changes_home_figure(app_env):
    at = _run()
    before = _names(at)
    assert before and all(", no cut (100.0% kept)" in n for n in before), before
    at.radio(key="_w_g_cut_choice").set_value("1").run()
    _assert_clean(at)
    assert st_state(at, "g_cut_choice") == "1"
    after = _names(at)
    assert len(after) == len(before) and all(", 1 sigma (" in n for n in after), after  # same curves, cut 1 sigma


def st_state(at, key):
    return at.session_state[key]


def test_cut_persists_across_pages(app_env):
    at = _run()
    at.radio(key="_w_g_cut_choice").set_value("2").run()
    at.switch_page("pages/3_RMSE_vs_depth.py").run()
    _assert_clean(at)
    assert at.radio(key="_w_g_cut_choice").value == "2"
    assert "2 sigma" in _spec(at)


def test_free_k_cut(app_env):
    at = _run("3_RMSE_vs_depth.py")
    at.radio(key="_w_g_cut_choice").set_value("free").run()
    at.number_input(key="_w_g_cut_k").set_value(1.5).run()
    _assert_clean(at)
    assert "1.5 sigma" in _spec(at)


def test_method_change_changes_rmse_figure(app_env):
    at = _run("3_RMSE_vs_depth.py")
    before = json.loads(_spec(at))
    at.multiselect(key="_w_g_methods").set_value(["mlp", "ppnn", "slp"]).run()
    _assert_clean(at)
    after = json.loads(_spec(at))
    names = {t.get("name") for t in after["data"]}
    assert any("SLP" in str(n) for n in names), names
    assert len(after["data"]) > len(before["data"])


def test_rmse_all_cuts_toggle(app_env):
    at = _run("3_RMSE_vs_depth.py")
    n_before = len(json.loads(_spec(at))["data"])
    at.toggle(key="rmse_compare_cuts").set_value(True).run()
    _assert_clean(at)
    assert len(json.loads(_spec(at))["data"]) > n_before


def test_deviation_projection_changes_figure(app_env):
    at = _run("4_Deviation_distributions.py")
    layout = _fig(at)["layout"]
    assert [layout[a]["title"]["text"] for a in ("xaxis", "xaxis2")] == [
        "dtheta = theta_out - theta_in (rad)", "dx = x_out - x_in (mm)"]
    at.radio(key="dev_direction").set_value("y").run()
    _assert_clean(at)
    layout = _fig(at)["layout"]
    assert [layout[a]["title"]["text"] for a in ("xaxis", "xaxis2")] == [
        "dphi = phi_out - phi_in (rad)", "dy = y_out - y_in (mm)"]
    assert {n.split()[1] for n in _names(at)} == {"dphi_rad", "dy_mm"}  # histogram and fit of each


def test_error_vs_deviation_variable_changes_figure(app_env):
    at = _run("5_Error_vs_deviation.py")
    layout = _fig(at)["layout"]
    assert (layout["title"]["text"], layout["xaxis"]["title"]["text"]) == (
        "RMSE vs dtheta_rad", "dtheta = theta_out - theta_in (rad)")
    at.radio(key="err_variable_kind").set_value("position").run()
    _assert_clean(at)
    layout = _fig(at)["layout"]
    assert (layout["title"]["text"], layout["xaxis"]["title"]["text"]) == ("RMSE vs dx_mm", "dx = x_out - x_in (mm)")
    assert _names(at) == ["tracks per bin +- sqrt(n)", "tracks per bin", "MLP RMSE", "PPNN RMSE"]


def test_track_explorer_redraw_and_index(app_env):
    at = _run("6_Track_explorer.py", {"drmse_tab": "Tracks by quantile"})
    _assert_clean(at)
    picked = [c.value for c in at.caption if str(c.value).startswith("Track indices")]
    at.number_input(key="drmse_seed").set_value(7).run()
    _assert_clean(at)
    picked2 = [c.value for c in at.caption if str(c.value).startswith("Track indices")]
    assert picked and picked2 and picked != picked2
    at.session_state["drmse_tab"] = "Any track"
    at.run()
    assert not [c for c in at.caption if str(c.value).startswith("Track indices")]  # lazy: one tab runs
    assert _fig(at, 0)["layout"]["title"]["text"] == "Track 0"
    names = _names(at, 0)
    at.number_input(key="drmse_index").set_value(3).run()
    _assert_clean(at)
    assert _fig(at, 0)["layout"]["title"]["text"] == "Track 3" and _names(at, 0) == names  # same methods
    rmse_tables = [df.value for df in at.dataframe if "rmse_x_mm" in getattr(df.value, "columns", [])]
    assert rmse_tables and {"mlp", "ppnn"} <= set(rmse_tables[0]["method"])


def _grouped_tracks(at) -> int:
    """The number of tracks the Second derivative page groups, from its note ``all N tracks ...``."""
    note = next(str(c.value) for c in at.caption if str(c.value).startswith("all "))
    return int(note.split()[1].replace(",", ""))


def test_second_derivative_cut_changes_figure(app_env):
    at = _run("7_Second_derivative.py")
    at.toggle(key="d2_all_tracks").set_value(True).run()
    n_all = _grouped_tracks(at)
    assert _names(at) == ["Q1", "Q1 depth", "Q2", "Q2 depth", "Q3", "Q3 depth", "Q4", "Q4 depth"]
    at.radio(key="_w_g_cut_choice").set_value("2").run()
    _assert_clean(at)
    assert 0 < _grouped_tracks(at) < n_all  # the 2 sigma cut leaves fewer improved tracks to group
    assert _names(at) == ["Q1", "Q1 depth", "Q2", "Q2 depth", "Q3", "Q3 depth", "Q4", "Q4 depth"]


def test_slab_cut_changes_figure(app_env):
    at = _run("8_Slab_phantom.py")
    before = _names(at)
    assert len(before) == 8 and all(n.endswith("no cut") or n.endswith("no cut 95% CI") for n in before), before
    at.radio(key="_w_g_cut_choice").set_value("3").run()
    _assert_clean(at)
    assert _names(at) == [n.replace("no cut", "3 sigma") for n in before]
    notes = [str(c.value) for c in at.caption if str(c.value).startswith("MLP calibration")]
    assert len(notes) == 1 and "Schulte et al. 2008" in notes[0] and "REFERENCE.md" not in notes[0]


def test_execution_time_toggle(app_env):
    at = _run("9_Execution_time.py")
    assert _names(at) == ["this machine", "study"]
    at.toggle(key="time_include_study").set_value(False).run()
    _assert_clean(at)
    assert _names(at) == ["this machine"]


def test_training_history_log_toggle(app_env):
    at = _run("10_Training_history.py")
    assert _fig(at)["layout"]["yaxis"]["type"] == "log"
    at.toggle(key="hist_log_y").set_value(False).run()
    _assert_clean(at)
    fig = _fig(at)
    assert fig["layout"]["yaxis"]["type"] == "linear" and [t["name"] for t in fig["data"]] == ["train", "validation"]


def test_data_preview_slider_changes_figure(app_env):
    at = _run("1_Data.py")
    n_before = len(json.loads(_spec(at))["data"])
    at.slider(key="data_n_tracks_shown").set_value(9).run()
    _assert_clean(at)
    assert len(json.loads(_spec(at))["data"]) == 9 != n_before


def test_data_upload_broken_file_shows_error(app_env):
    at = _run("1_Data.py")
    before = sorted(p.name for p in app_env.data_dir.iterdir())
    at.file_uploader(key="data_upload_file").set_value(("broken.h5", b"not an hdf5 file at all", "application/x-hdf5"))
    at.run()
    assert not at.exception
    errors = [str(e.value) for e in at.error]
    assert errors and "expected an HDF5" in errors[0]
    assert sorted(p.name for p in app_env.data_dir.iterdir()) == before


def test_data_upload_valid_trackset_is_selected(app_env, tmp_path):
    from ppnn.sim.synthetic import make_synthetic_trackset
    from ppnn.io.trackset import write_trackset

    src = write_trackset(tmp_path / "mine.h5", make_synthetic_trackset(300, seed=3))
    at = _run("1_Data.py")
    at.file_uploader(key="data_upload_file").set_value(("mine.h5", src.read_bytes(), "application/x-hdf5"))
    at.run()
    _assert_clean(at)
    assert any("Saved as mine" in str(s.value) for s in at.success)
    assert at.session_state["g_dataset"].startswith("file:mine")
    (app_env.data_dir / at.session_state["g_dataset"][5:]).unlink()


def test_models_page_refuses_broken_model(app_env):
    at = _run("2_Models.py")
    _assert_clean(at)
    at.file_uploader(key="models_upload_files").set_value([
        ("model.safetensors", b"\x80\x04junk-pickle", "application/octet-stream"),
        ("meta.json", b"{\"energy_MeV\": 200}", "application/json"),
    ])
    at.run()
    assert not at.exception
    assert at.error and "safetensors" in str(at.error[0].value)


def test_train_page_trains_and_saves(app_env):
    at = _run("11_Train.py")
    _assert_clean(at)
    at.number_input(key="train_epochs").set_value(1)
    at.number_input(key="train_protons").set_value(2000)
    at.text_input(key="train_name").set_value("ppnn-apptest")
    form_buttons = [b for b in at.button if "Train" in str(b.label)]
    form_buttons[0].click().run()
    _assert_clean(at)
    saved = app_env.model_dir / "ppnn-apptest"
    assert (saved / "meta.json").is_file() and (saved / "model.safetensors").is_file()
    meta = json.loads((saved / "meta.json").read_text())
    assert meta["energy_MeV"] == pytest.approx(200.0)
    # trained on a fresh simulation with a training seed, not on the evaluation set
    from ppnn.sim.datasets import DEFAULT_DATASETS, TRAINING_SEED_BASE

    assert meta["training_data"]["seed"] == TRAINING_SEED_BASE + 0 != DEFAULT_DATASETS["water200_full"].seed
    assert "train-water200_full-n2000-s0" in str(meta["training_data"].get("file"))
    assert at.get("plotly_chart"), "no live loss curve"
    # training again under the same name is refused, the saved model is untouched
    mtime = (saved / "model.safetensors").stat().st_mtime_ns
    form_buttons = [b for b in at.button if "Train" in str(b.label)]
    form_buttons[0].click().run()
    assert at.error and "already exists" in str(at.error[0].value)
    assert (saved / "model.safetensors").stat().st_mtime_ns == mtime
    shutil.rmtree(saved)
    (app_env.data_dir / "train-water200_full-n2000-s0.h5").unlink()


# ------------------------------------------------------------------------------------------ helpers
def test_cut_choice():
    assert state.cut_k_from_choice("none", 2.5) is None
    assert state.cut_k_from_choice("2", 9.0) == 2.0
    assert state.cut_k_from_choice("free", 2.5) == 2.5
    with pytest.raises(PPNNError, match="sigma cut k: expected > 0"):
        state.cut_k_from_choice("free", 0.0)
    with pytest.raises(PPNNError, match="sigma cut: expected one of"):
        state.cut_k_from_choice("4", 1.0)


def test_session_defaults_are_prefixed_and_not_shared():
    assert all(k.startswith(state.PAGE_PREFIXES) for k in state.SESSION_DEFAULTS)
    a, b = {}, {"g_cut_choice": "3"}
    state.init_session_state(a)
    state.init_session_state(b)
    assert b["g_cut_choice"] == "3"  # an existing value is kept
    a["g_methods"].append("slp")
    assert b["g_methods"] == ["mlp", "ppnn"]  # defaults are copied, not shared


def test_settings_from_env_errors_name_the_variable():
    s = settings.AppSettings.from_env({"PPNN_APP_PROTONS": "5000", "PPNN_APP_DATA_DIR": "/x/tracks"})
    assert s.protons == 5000 and s.data_dir == Path("/x/tracks")
    with pytest.raises(PPNNError, match="PPNN_APP_MAX_UPLOAD_MB: expected an integer"):
        settings.AppSettings.from_env({"PPNN_APP_MAX_UPLOAD_MB": "lots"})
    with pytest.raises(PPNNError, match="PPNN_APP_PROTONS: expected >= 100"):
        settings.AppSettings.from_env({"PPNN_APP_PROTONS": "5"})


def test_default_dataset_path_carries_size(tmp_path):
    s = settings.AppSettings(data_dir=tmp_path, model_dir=tmp_path, protons=5000)
    assert discovery.default_dataset_path("water200_full", s).name == "water200_full-n5000.h5"
    full = dataclasses.replace(s, protons=None)
    assert discovery.default_dataset_path("water200_full", full).name == "water200_full.h5"
    # size-tagged default files are not listed again as user files
    (tmp_path / "water200_full-n5000.h5").write_bytes(b"x")
    (tmp_path / "mine.h5").write_bytes(b"x")
    (tmp_path / ".upload-1.h5.part").write_bytes(b"x")
    files = [d.label for d in discovery.list_datasets(s) if d.kind == "file"]
    assert files == ["mine.h5"]


def test_upload_size_limit_and_suffix():
    with pytest.raises(uploads.UploadError, match="over the upload limit of 1 MB"):
        uploads.check_upload("a.h5", 2 * 2**20, allowed_suffixes=(".h5",), max_bytes=2**20)
    with pytest.raises(uploads.UploadError, match="expected a name ending in .h5"):
        uploads.check_upload("a.txt", 10, allowed_suffixes=(".h5",), max_bytes=2**20)
    with pytest.raises(uploads.UploadError, match="empty"):
        uploads.check_upload("a.h5", 0, allowed_suffixes=(".h5",), max_bytes=2**20)


def test_upload_trackset_validated_never_overwrites(tmp_path):
    from ppnn.sim.synthetic import make_synthetic_trackset
    from ppnn.io.trackset import read_trackset, write_trackset

    src = write_trackset(tmp_path / "src" / "t.h5", make_synthetic_trackset(200, seed=1))
    dest = tmp_path / "tracks"
    data = src.read_bytes()
    first = uploads.ingest_trackset("my tracks.h5", data, dest, max_bytes=2**30)
    assert first.name == "my_tracks.h5" and read_trackset(first).n_tracks == 200
    second = uploads.ingest_trackset("my tracks.h5", data, dest, max_bytes=2**30)
    assert second.name == "my_tracks-1.h5"
    assert first.read_bytes() == data
    with pytest.raises(uploads.UploadError, match="expected an HDF5 track set"):
        uploads.ingest_trackset("x.h5", b"GARBAGE" * 10, dest, max_bytes=2**30)
    with pytest.raises(TrackSetError, match="x.h5"):
        uploads.ingest_trackset("x.h5", uploads.HDF5_SIGNATURE + b"\0" * 100, dest, max_bytes=2**30)
    with pytest.raises(uploads.UploadError, match="ROOT file"):
        uploads.ingest_trackset("x.h5", b"root" + b"\0" * 100, dest, max_bytes=2**30)
    assert sorted(p.name for p in dest.iterdir()) == ["my_tracks-1.h5", "my_tracks.h5"]


def test_upload_model_validation(tmp_path, app_env):
    good = next(m for m in discovery.list_models(app_env.model_dir) if m.error is None)
    w = (good.path / "model.safetensors").read_bytes()
    meta = (good.path / "meta.json").read_bytes()
    dest = tmp_path / "models"
    with pytest.raises(uploads.UploadError, match="exactly two files"):
        uploads.ingest_model([("model.safetensors", w)], dest, max_bytes=2**30)
    with pytest.raises(uploads.UploadError, match="invalid JSON"):
        uploads.ingest_model([("model.safetensors", w), ("meta.json", b"{nope")], dest, max_bytes=2**30)
    with pytest.raises(uploads.UploadError, match="'z_mm' is missing"):
        uploads.ingest_model([("model.safetensors", w), ("meta.json", b'{"energy_MeV": 200}')], dest,
                             max_bytes=2**30)
    with pytest.raises(uploads.UploadError, match="safetensors header"):
        uploads.ingest_model([("model.safetensors", b"\x10\0\0\0\0\0\0\0{bad json....."), ("meta.json", meta)],
                             dest, max_bytes=2**30)
    # weights that do not match the metadata's sha256 are refused by load_model
    tampered = bytearray(w)
    tampered[-1] ^= 0xFF
    with pytest.raises(ModelError):
        uploads.ingest_model([("model.safetensors", bytes(tampered)), ("meta.json", meta)], dest, max_bytes=2**30)
    assert not [p for p in dest.iterdir() if not p.name.startswith(".")]
    saved = uploads.ingest_model([("w.safetensors", w), ("meta.json", meta)], dest, max_bytes=2**30)
    again = uploads.ingest_model([("w.safetensors", w), ("meta.json", meta)], dest, max_bytes=2**30)
    assert saved != again and (saved / "model.safetensors").read_bytes() == w
    assert not [p for p in dest.iterdir() if p.name.startswith(".")], "staging folder left behind"


def test_model_compatibility_refuses_other_energy_and_flags_phantom():
    z = np.linspace(0.0, 200.0, 201)
    m = discovery.ModelEntry(name="m", path=Path("."), meta={"energy_MeV": 200.0, "z_mm": z.tolist(),
                                                            "phantom": {"name": "water"}})
    assert discovery.model_compatibility(m, energy_MeV=200.0, z_mm=z, phantom_name="water") == (True, [])
    ok, notes = discovery.model_compatibility(m, energy_MeV=230.0, z_mm=z, phantom_name="water")
    assert not ok and "230" in notes[0]
    ok, notes = discovery.model_compatibility(m, energy_MeV=200.0, z_mm=z[:101], phantom_name="water")
    assert not ok and "data set has 101" in notes[0]
    ok, notes = discovery.model_compatibility(m, energy_MeV=200.0, z_mm=z, phantom_name="slab")
    assert ok and "slab" in notes[0]


def test_merged_evaluation_equals_joint_evaluation():
    import pandas as pd

    from ppnn.eval.evaluation import evaluate_trackset
    from ppnn.reco.registry import make_estimator
    from ppnn.sim.synthetic import make_synthetic_trackset

    ts = make_synthetic_trackset(1500, seed=2, nuclear_fraction=0.05)
    est = {m: make_estimator(m, ts.z_mm, energy_MeV=200.0) for m in ("mlp", "slp")}
    kw = dict(dataset="syn", n_boot=6, seed=4)
    joint = evaluate_trackset(ts, est, **kw)
    merged = evalmerge.merge_evaluations([evaluate_trackset(ts, {m: e}, **kw) for m, e in est.items()])
    assert merged.methods == ("mlp", "slp")
    for k in (None, 1.0, 2.5):
        pd.testing.assert_frame_equal(merged.rmse_vs_depth(ks=(k,)), joint.rmse_vs_depth(ks=(k,)))
    other = evaluate_trackset(ts, {"slp": est["slp"]}, dataset="syn", n_boot=6, seed=5)
    with pytest.raises(PPNNError, match="differs"):
        evalmerge.merge_evaluations([joint, other])


def test_figure_registry_is_bounded_and_replaces():
    reg: dict = {}
    for i in range(5):
        figure_basket.register_figure(reg, f"Fig {i}", title="t", figure=None, table=None, page="p", max_items=3)
    assert list(reg) == ["fig-2", "fig-3", "fig-4"]
    figure_basket.register_figure(reg, "Fig 3", title="new", figure=None, table=None, page="p", max_items=3)
    assert list(reg) == ["fig-2", "fig-4", "fig-3"] and reg["fig-3"].title == "new"


def test_subsample_indices():
    idx = sampling.subsample_indices(1000, 100, seed=1)
    assert idx.size == 100 and np.all(np.diff(idx) > 0) and idx.max() < 1000
    assert np.array_equal(idx, sampling.subsample_indices(1000, 100, seed=1))
    assert np.array_equal(sampling.subsample_indices(50, 100), np.arange(50))


def test_streamlit_config_is_offline_safe():
    import tomllib

    cfg = tomllib.loads((ROOT / ".streamlit" / "config.toml").read_text())
    assert cfg["server"]["headless"] is True
    assert cfg["server"]["address"] == "127.0.0.1"
    assert cfg["browser"]["gatherUsageStats"] is False


def test_pages_do_not_compute():
    """Pages call app_support only: no numpy, no estimator, no analysis import in a page."""
    for page in [ROOT / "app.py", *sorted((ROOT / "pages").glob("*.py"))]:
        src = page.read_text()
        for forbidden in ("import numpy", "from ppnn.analysis", "from ppnn.reco.registry", "import torch"):
            assert forbidden not in src, f"{page.name} imports {forbidden!r}"



def test_error_scatter_is_subsampled_and_says_so(app_env, monkeypatch):
    monkeypatch.setenv("PPNN_APP_MAX_POINTS", "500")
    at = _run("5_Error_vs_deviation.py")
    at.toggle(key="err_show_scatter").set_value(True).run()
    _assert_clean(at)
    assert len(at.get("plotly_chart")) == 2
    notes = [str(c.value) for c in at.caption if "projections per method" in str(c.value)]
    assert notes and notes[0].startswith("showing 250 of")
    fig = json.loads(_spec(at, 1))
    assert fig["data"], "scatter has no traces"


def _gate_root_bytes(tmp_path: Path, n_events: int = 30, n_planes: int = 11) -> bytes:
    """A minimal GATE phase space: straight protons crossing planes 10 mm apart (one tree)."""
    import uproot

    rng = np.random.default_rng(0)
    ev = np.repeat(np.arange(n_events), n_planes)
    plane = np.tile(np.arange(n_planes), n_events)
    slope = np.repeat(rng.normal(0.0, 0.01, n_events), n_planes)
    z = 10.0 * plane
    b = {
        "EventID": ev.astype(np.int32), "TrackID": np.ones(ev.size, np.int32),
        "ParentID": np.zeros(ev.size, np.int32), "PDGCode": np.full(ev.size, 2212, np.int32),
        "KineticEnergy": (200.0 - 0.5 * plane).astype(np.float64),
        "PrePosition_X": slope * z, "PrePosition_Y": 0.5 * slope * z, "PrePosition_Z": z - 50.0,
        "Direction_X": slope / np.sqrt(1 + 1.25 * slope**2), "Direction_Y": 0.5 * slope / np.sqrt(1 + 1.25 * slope**2),
        "Direction_Z": 1 / np.sqrt(1 + 1.25 * slope**2),
    }
    path = tmp_path / "phsp.root"
    with uproot.recreate(path) as f:
        f.mktree("PhaseSpace", {k: v.dtype for k, v in b.items()})
        f["PhaseSpace"].extend(b)
    return path.read_bytes()


def test_data_upload_gate_root(app_env, tmp_path):
    at = _run("1_Data.py")
    at.file_uploader(key="data_upload_file").set_value(("run1.root", b"just text, not ROOT", "application/octet-stream"))
    at.run()
    assert not at.exception
    assert at.error and "expected a ROOT file" in str(at.error[0].value)
    at.file_uploader(key="data_upload_file").set_value(("run1.root", _gate_root_bytes(tmp_path),
                                                        "application/octet-stream"))
    at.run()
    _assert_clean(at)
    assert any("Saved as gate-run1" in str(s.value) for s in at.success), [s.value for s in at.success]
    saved = app_env.data_dir / at.session_state["g_dataset"][5:]
    from ppnn.io.trackset import read_trackset

    ts = read_trackset(saved)
    assert ts.n_tracks == 30 and ts.meta.source == "gate-import"
    saved.unlink()


def test_bounded_store_is_lru_and_bounded():
    from ppnn.app.store import BoundedStore

    s = BoundedStore(max_items=2)
    calls = []
    make = lambda v: (lambda: calls.append(v) or v)  # noqa: E731
    assert s.get_or_create("a", make(1)) == 1
    assert s.get_or_create("b", make(2)) == 2
    assert s.get_or_create("a", make(99)) == 1  # cached: factory not called
    s.get_or_create("c", make(3))  # evicts the least recently used ("b")
    assert "b" not in s and "a" in s and "c" in s and len(s) == 2
    assert calls == [1, 2, 3]
    with pytest.raises(ValueError, match="max_items"):
        BoundedStore(0)


def test_data_simulate_form_creates_and_selects_a_data_set(app_env):
    at = _run("1_Data.py")
    at.number_input(key="data_sim_protons").set_value(500)
    at.number_input(key="data_sim_seed").set_value(11)
    [b for b in at.button if str(b.label) == "Simulate"][0].click().run()
    _assert_clean(at)
    name = "sim-water200MeV-full-n500-s11.h5"
    assert at.session_state["g_dataset"] == f"file:{name}"
    assert any(name in str(s.value) for s in at.success)
    from ppnn.io.trackset import open_trackset

    with open_trackset(app_env.data_dir / name) as r:
        assert r.meta.protons_simulated == 500 and r.meta.seed == 11 and r.meta.physics == "full"
    assert any(name in str(m.value) for m in at.subheader)  # the summary shows the new data set
    (app_env.data_dir / name).unlink()


def test_models_page_upload_flags_other_energy(app_env):
    m230 = next(m for m in discovery.list_models(app_env.model_dir) if m.energy_MeV == 230.0)
    before = {m.name for m in discovery.list_models(app_env.model_dir)}
    at = _run("2_Models.py")  # data set: water200_full (200 MeV)
    at.file_uploader(key="models_upload_files").set_value([
        ("weights.safetensors", (m230.path / "model.safetensors").read_bytes(), "application/octet-stream"),
        ("meta.json", (m230.path / "meta.json").read_bytes(), "application/json"),
    ])
    at.run()
    _assert_clean(at)
    assert any("Saved as model" in str(s.value) for s in at.success)
    warnings = [str(w.value) for w in at.warning]
    assert any("does not fit" in w and "230" in w for w in warnings), warnings
    new = {m.name for m in discovery.list_models(app_env.model_dir)} - before
    assert len(new) == 1
    shutil.rmtree(app_env.model_dir / new.pop())


def test_model_follows_data_set_until_picked(app_env):
    models = {m.name: m for m in discovery.list_models(app_env.model_dir)}
    at = _run()
    m = models[at.session_state["g_model"]]
    assert m.energy_MeV == 200.0 and m.meta.get("physics") == "full"
    at.selectbox(key="_w_g_dataset").set_value("water230_full").run()
    _assert_clean(at)
    assert models[at.session_state["g_model"]].energy_MeV == 230.0
    # an explicit pick is kept; a pick that does not fit the data set is refused with a warning
    other = next(n for n, e in models.items() if e.energy_MeV == 200.0  # a study PPNN (PPNN+ is not offered)
                 and (e.meta or {}).get("architecture", {}).get("type") != "ppnn-plus")
    at.selectbox(key="_w_g_model").set_value(other).run()
    assert at.session_state["g_model"] == other
    assert any("refused for this data set" in str(w.value) and "230" in str(w.value) for w in at.warning)
    assert not at.exception


def test_second_derivative_all_tracks_toggle(app_env):
    at = _run("7_Second_derivative.py")
    at.toggle(key="d2_all_tracks").set_value(True).run()
    _assert_clean(at)
    notes = [str(c.value) for c in at.caption if str(c.value).startswith(("all ", "histograms of"))]
    assert notes and notes[0].startswith("all ")


def test_second_derivative_view_subsamples_and_says_so():
    from ppnn.eval.evaluation import evaluate_trackset
    from ppnn.analysis import figure_views as views
    from ppnn.reco.registry import make_estimator
    from ppnn.sim.synthetic import make_synthetic_trackset

    ts = make_synthetic_trackset(3000, seed=4, nuclear_fraction=0.1)
    # two different estimators stand in for MLP and PPNN: only their per-track difference matters here
    est = {"mlp": make_estimator("mlp", ts.z_mm, energy_MeV=200.0), "ppnn": make_estimator("slp", ts.z_mm,
                                                                                         energy_MeV=200.0)}
    ev = evaluate_trackset(ts, est, dataset="syn", n_boot=0)
    n_improved = int((views.per_track_delta(ev) < 0).sum())
    assert n_improved > 500
    note = views.second_derivative_view(ev, ts.x_mm, max_tracks=500).note
    assert note.startswith("histograms of a random 500 of the") and f"{n_improved:,}" in note
    full = views.second_derivative_view(ev, ts.x_mm)
    assert full.note == f"all {n_improved:,} tracks with delta-RMSE < 0"
    assert int(full.summary["count"].sum()) == n_improved  # one depth of the maximum per grouped track


# ------------------------------------------------------------------------------------------ page behaviour and figure cosmetics
def test_track_explorer_redraw_button_steps_the_seed(app_env):
    """Re-draw sets the seed widget through a callback (it crashed with
    StreamlitWidgetAlreadyInstantiatedError) and draws other tracks."""
    at = _run("6_Track_explorer.py", {"drmse_tab": "Tracks by quantile"})
    picked = [c.value for c in at.caption if str(c.value).startswith("Track indices")]
    at.button(key="drmse_redraw").click().run()
    _assert_clean(at)
    assert at.number_input(key="drmse_seed").value == 1
    again = [c.value for c in at.caption if str(c.value).startswith("Track indices")]
    assert picked and again and picked != again
    at.button(key="drmse_redraw").click().run()
    assert at.number_input(key="drmse_seed").value == 2


def test_mlp_calibrated_for_any_energy_from_the_set_record(app_env):
    """A 250 MeV water set (no built-in coefficients) gets the MLP fitted to its own mean
    1/(beta^2 p^2), and the page says so; 200 MeV uses the built-in Schulte set."""
    from ppnn.sim.phantom import water_phantom
    from ppnn.sim.transport import SimulationConfig, simulate_to_file

    path = app_env.data_dir / "water250.h5"
    simulate_to_file(SimulationConfig(water_phantom(200.0), 250.0, "em", 800, 3), path)
    try:
        at = _run("3_RMSE_vs_depth.py", {"g_dataset": "file:water250.h5"})
        _assert_clean(at)
        notes = [str(c.value) for c in at.caption if str(c.value).startswith("MLP calibration:")]
        assert notes and "fitted from this water track set" in notes[0], notes
        names = {t.get("name") for t in json.loads(_spec(at))["data"]}
        assert any("MLP" in str(n) for n in names), names
        # no 250 MeV PPNN model: said in one line, not an error
        assert any("PPNN not shown" in str(c.value) and "250" in str(c.value) for c in at.caption)
        at = _run("3_RMSE_vs_depth.py")
        notes = [str(c.value) for c in at.caption if str(c.value).startswith("MLP calibration:")]
        assert notes and "built-in" in notes[0] and "Schulte" in notes[0], notes
    finally:
        path.unlink()


def test_default_model_is_the_shipped_model_of_the_data_set(app_env):
    """The sidebar follows ppnn.nn.shipped.select_shipped_model: full -> full, EM -> EM, 230 -> 230,
    slab -> the 230 MeV water model; also before a default set is simulated (from its configuration)."""
    s = app_env
    models = [m for m in discovery.list_models(s.model_dir) if m.error is None]
    by_key = {d.key: d for d in discovery.list_datasets(s)}
    want = {"water200_full": "ppnn-water200-full", "water200_em": "ppnn-water200-em",
            "water230_full": "ppnn-water230-full", "slab230_full": "ppnn-water230-full"}
    for key, name in want.items():
        meta = discovery.expected_meta(by_key[key], s)
        assert discovery.preferred_model(models, meta, s.model_dir).name == name, key
    for key in ("water200_em", "water230_full"):
        at = _run(None, {"g_dataset": key})
        _assert_clean(at)
        assert at.session_state["g_model"] == want[key]
    with pytest.raises(ModelError, match="150 MeV"):
        discovery.preferred_model(models, {**discovery.expected_meta(by_key["water200_full"], s), "energy_MeV": 150.0},
                                  s.model_dir)


def test_stale_default_set_is_listed_as_outdated(tmp_path, monkeypatch):
    """A default set simulated with other physics is not 'there': listed as outdated, simulated again."""
    import ppnn.sim.datasets as ds

    s = settings.AppSettings(data_dir=tmp_path, model_dir=tmp_path, protons=300, dataset_names=("water200_em",))
    ds.ensure_dataset("water200_em", tmp_path, n_protons=300)
    entry = next(d for d in discovery.list_datasets(s) if d.key == "water200_em")
    assert entry.exists and not entry.stale and entry.label == "water200_em"
    monkeypatch.setattr(discovery, "dataset_is_current", lambda path, config: False)
    discovery._is_current_at.cache_clear()
    entry = next(d for d in discovery.list_datasets(s) if d.key == "water200_em")
    assert entry.stale and not entry.exists and "outdated" in entry.label
    discovery._is_current_at.cache_clear()


def test_model_upload_is_one_rename(tmp_path, app_env, monkeypatch):
    """The validated model folder gets its name in one os.replace; nothing else is renamed."""
    import ppnn.io.atomic as atomic

    good = next(m for m in discovery.list_models(app_env.model_dir) if m.error is None)
    files = [("w.safetensors", (good.path / "model.safetensors").read_bytes()),
             ("meta.json", (good.path / "meta.json").read_bytes())]
    renames = []
    real = atomic.os.replace
    monkeypatch.setattr(atomic.os, "replace", lambda a, b: (renames.append((Path(a), Path(b))), real(a, b))[1])
    saved = uploads.ingest_model(files, tmp_path, max_bytes=2**30)
    assert [b for _, b in renames] == [saved] and renames[0][0].parent == tmp_path
    assert sorted(p.name for p in saved.iterdir()) == ["meta.json", "model.safetensors"]
    assert [p.name for p in tmp_path.iterdir()] == [saved.name]  # no staging folder left


def test_display_path_is_relative_to_the_project(tmp_path):
    assert settings.display_path(settings.PROJECT_DIR / "data" / "tracks") == "data/tracks"
    assert settings.display_path(tmp_path) == str(tmp_path)  # outside the project: as configured


def test_train_recipe_help_says_what_the_recipe_does():
    from ppnn.app.training_ui import RECIPE_HELP
    from ppnn.nn.training import RECIPES

    assert set(RECIPE_HELP) == set(RECIPES)
    for name, r in RECIPES.items():
        assert ("no early stopping" in RECIPE_HELP[name]) == (not r.get("patience")), RECIPE_HELP[name]
        assert f"batch {r['batch_size']}" in RECIPE_HELP[name]


def test_home_lists_generated_sets_and_relative_paths(app_env):
    at = _run()
    _assert_clean(at)
    table = at.dataframe[0].value
    assert "not generated yet" not in " ".join(map(str, table["tracks"]))
    caption = [str(c.value) for c in at.caption if str(c.value).startswith("Data:")][0]
    assert str(settings.PROJECT_DIR) not in caption


def test_figures_use_their_own_layout_not_streamlits_theme(app_env):
    at = _run("6_Track_explorer.py")
    charts = at.get("plotly_chart")
    assert charts and all(c.proto.theme == "" for c in charts), [c.proto.theme for c in charts]


def test_figure_cosmetics():
    """Example-track panel titles on two short lines (no 'nan'); the error-vs-deviation right log
    axis with its own ticks, not the primary axis's grid (which gave labels like 1.078686)."""
    from ppnn.analysis.error_vs_deviation import error_vs_deviation_figure, error_vs_deviation_table
    from ppnn.analysis.examples import examples_figure, examples_table

    z = np.linspace(0.0, 200.0, 5)
    x = np.zeros((2, 5))
    df = examples_table(z, [3, 8], x, {"mlp": x}, delta_rmse=np.array([-0.01, -0.5]),
                        group_labels=["0-50 %", "50-100 %"])
    titles = [a.text for a in examples_figure(df).layout.annotations]
    assert titles == ["0-50 %<br>track 3, dRMSE -0.010 mm", "50-100 %<br>track 8, dRMSE -0.500 mm"]
    single = examples_table(z, [3], x[:1], {"mlp": x[:1]}, group_labels=["x vs depth"])
    assert [a.text for a in examples_figure(single).layout.annotations] == ["x vs depth<br>track 3"]
    rng = np.random.default_rng(1)
    dev = rng.normal(0.0, 0.04, 2000)
    table = error_vs_deviation_table(dev, {"mlp": 1.0 + np.abs(dev) * 10}, mu=0.0, sigma=0.04)
    fig = error_vs_deviation_figure(table, mu=0.0, sigma=0.04, ks=(1.0,))
    assert fig.layout.yaxis2.type == "log" and fig.layout.yaxis2.tickmode == "auto"
