"""Objects in air in the app, under AppTest: the Imaging page's hull option (its outline drawn over the
images at the hull's own radius), the DICOM CT upload (a valid file becomes a phantom, a broken one one
line), and the Data page's water thickness (the same library call as ``ppnn simulate --thickness-mm``)."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import pytest

from appenv import assert_clean, run_page

from ppnn.app import imaging_view, settings, uploads
from ppnn.core.errors import PPNNError

ROOT = Path(__file__).resolve().parents[1]
HULL = "hull (known)"


@pytest.fixture(scope="module")
def app_env(tmp_path_factory):
    """Tiny environment: no track set, small imaging default; uploaded phantoms in a temporary folder."""
    mp = pytest.MonkeyPatch()
    root = tmp_path_factory.mktemp("ppnn_air")
    for k, v in {"PPNN_APP_DATA_DIR": str(root / "tracks"), "PPNN_APP_MODEL_DIR": str(root / "models"),
                 "PPNN_APP_BENCH_DIR": str(root / "bench"), "PPNN_APP_IMAGING_PROTONS": "1500",
                 "PPNN_APP_DATASETS": "water200_full"}.items():
        mp.setenv(k, v)
    mp.setattr(uploads, "phantom_upload_dir", lambda: root / "phantoms")
    yield settings.AppSettings.from_env(), root
    mp.undo()


@pytest.fixture(scope="module")
def dicom_files(tmp_path_factory) -> dict[str, bytes]:
    pytest.importorskip("pydicom")
    from appenv import write_ct_dicom

    d = tmp_path_factory.mktemp("dcm")
    return {"disc.dcm": write_ct_dicom(d / "disc.dcm").read_bytes(),
            "mr.dcm": write_ct_dicom(d / "mr.dcm", modality="MR").read_bytes(),
            "broken.dcm": b"\x00" * 64 + b"not a DICOM file at all"}



def _images(at) -> dict:
    return json.loads(at.get("plotly_chart")[0].proto.spec)


def _hull_traces(fig: dict) -> list[dict]:
    return [t for t in fig["data"] if t["type"] == "scatter" and t.get("name", "").startswith("hull")]


def _array(v) -> np.ndarray:
    """A figure's array as sent to the browser: a list, or plotly's typed array {dtype, bdata (base64)}."""
    if isinstance(v, dict):
        return np.frombuffer(base64.b64decode(v["bdata"]), dtype=np.dtype(v["dtype"])).astype(float)
    return np.array([np.nan if e is None else e for e in v], dtype=float)


def _xy(trace: dict) -> tuple[np.ndarray, np.ndarray]:
    return _array(trace["x"]), _array(trace["y"])


def test_ct_with_the_known_hull_draws_its_outline_and_leaves_ppnn_out(app_env):
    at = run_page("pages/12_Imaging.py", {"imaging_mode": "ct", "imaging_phantom": "ctp404-air",
                                      "imaging_methods": ["slp", "ppnn", "ppnn-plus"], "imaging_protons": 2000,
                                      "imaging_angles": 4, "imaging_hull": "known"})
    assert_clean(at)
    assert at.radio(key="imaging_hull").options == ["none", "known", "carve"]
    assert "forbild-head" in at.selectbox(key="imaging_phantom").options
    notes = [str(i.value) for i in at.info]
    assert notes == ["Left out: PPNN: no path model on a hull segment (hull none shows PPNN)"], notes
    fig = _images(at)
    heat = [t for t in fig["data"] if t["type"] == "heatmap"]
    # PPNN left out, no exception; PPNN+ runs on the hull segments (the learned path for any object)
    assert [t["name"] for t in heat] == ["truth", "slp", "ppnn-plus"]
    hull = _hull_traces(fig)
    assert [t["name"] for t in hull] == [HULL, HULL, HULL]  # one outline per panel, on its axes
    assert [(t.get("xaxis", "x"), t.get("yaxis", "y")) for t in hull] == [("x", "y"), ("x2", "y2"), ("x3", "y3")]
    x, z = _xy(hull[0])
    # ctp404-air: the 75 mm epoxy body about the rotation axis (0, 100) mm, in the image's x and z
    np.testing.assert_allclose(np.hypot(x - 0.0, z - 100.0), 75.0, atol=1e-6)
    assert x.min() == pytest.approx(-75.0) and x.max() == pytest.approx(75.0)
    # the images keep equal scales: each x axis anchored to its y axis at ratio 1
    lay = fig["layout"]
    assert (lay["xaxis"]["scaleanchor"], lay["xaxis2"]["scaleanchor"]) == ("y", "y2")
    assert lay["xaxis"]["scaleratio"] == 1.0
    assert _hull_traces(json.loads(at.get("plotly_chart")[1].proto.spec))  # the difference too


def test_radiograph_offers_no_carving_and_draws_the_hulls_shadow(app_env):
    at = run_page("pages/12_Imaging.py", {"imaging_phantom": "ctp404-air", "imaging_methods": ["slp"],
                                      "imaging_hull": "carve", "imaging_protons": 1500})
    assert_clean(at)
    assert at.radio(key="imaging_hull").options == ["none", "known"]
    assert at.session_state["imaging_hull"] == "none"  # carve is a CT's: reset
    assert not _hull_traces(_images(at))
    at.radio(key="imaging_hull").set_value("known")
    [b for b in at.button if str(b.label) == "Compute"][0].click().run()
    assert_clean(at)
    x, y = _xy(_hull_traces(_images(at))[0])
    np.testing.assert_array_equal(x[[0, 1, 3, 4]], [-75.0, -75.0, 75.0, 75.0])  # the body's shadow in x
    np.testing.assert_array_equal(y[[0, 1]], [-5.0, 5.0])  # over the image's 10 mm in y
    assert not at.info  # SLP has a hull model: nothing left out


def test_methods_the_library_cannot_build_for_a_phantom_are_left_out_in_one_line():
    """spiral-rods is 220 mm deep: the 200 MeV MLP (fitted over 200 mm) and the shipped PPNNs (201 planes)
    do not fit it; the radiograph is made along the others, the reasons are the library's own."""
    from ppnn.imaging.path_models import path_model

    cfg = imaging_view.radiograph_config("spiral-rods", 100.0, 600, 2)
    paths, left_out = imaging_view.method_paths(cfg, ["slp", "mlp", "ppnn", "true"])
    assert list(paths) == ["slp"] and list(left_out) == ["mlp", "ppnn"]
    with pytest.raises(Exception) as exc:
        path_model("mlp", cfg.simulation().z_mm, energy_MeV=200.0, thickness_mm=220.0, physics="full")
    assert left_out["mlp"] == str(exc.value) and "fitted over depths 0-200 mm" in left_out["mlp"]
    result = imaging_view.run_imaging("radiograph", "spiral-rods", ["slp", "mlp", "true"], 600, 100.0, 2, 2)
    assert list(result["images"]) == ["slp", "true"] and list(result["left_out"]) == ["mlp"]
    with pytest.raises(PPNNError, match="no chosen path estimator works here: MLP: "):
        imaging_view.run_imaging("radiograph", "spiral-rods", ["mlp"], 600, 100.0, 2, 2)


def test_a_phantom_not_in_air_with_a_hull_is_one_error_line(app_env):
    at = run_page("pages/12_Imaging.py", {"imaging_mode": "ct", "imaging_phantom": "ctp404", "imaging_methods": ["slp"],
                                      "imaging_protons": 2000, "imaging_angles": 4, "imaging_hull": "known"})
    assert not at.exception
    assert len(at.error) == 1 and "not in air" in str(at.error[0].value)


def test_dicom_upload_valid_is_a_phantom_broken_is_one_line(app_env, dicom_files):
    _, root = app_env
    at = run_page("pages/12_Imaging.py", {"imaging_mode": "ct", "imaging_methods": ["slp"], "imaging_protons": 2000,
                                      "imaging_angles": 4})
    assert_clean(at)
    for name in ("broken.dcm", "mr.dcm"):
        at.file_uploader(key="imaging_upload").set_value((name, dicom_files[name], "application/dicom")).run()
        assert not at.exception, [e.value for e in at.exception]
        errors = [str(e.value) for e in at.error]
        assert len(errors) == 1 and errors[0].startswith(f"Upload refused: CT phantom '{name}'"), errors
        assert "\n" not in errors[0]
    assert "not a CT image (Modality MR)" in errors[0]
    assert not (root / "phantoms").exists() or not any((root / "phantoms").iterdir())  # nothing left behind
    at.file_uploader(key="imaging_upload").set_value(("disc.dcm", dicom_files["disc.dcm"], "application/dicom")).run()
    assert_clean(at)
    assert any("Offered as phantom uploaded: disc.dcm" in str(s.value) for s in at.success)
    box = at.selectbox(key="imaging_phantom")
    saved = [o for o in box.options if o.startswith("uploaded:")]
    assert saved == ["uploaded: disc.dcm"]  # shown by its label
    picked = at.session_state["imaging_phantom"]
    assert Path(picked).read_bytes() == dicom_files["disc.dcm"] and Path(picked).parent.parent == root / "phantoms"
    # its CT with the known hull: the convex hull of the disc's 2 mm voxels (a 20 mm disc)
    at.radio(key="imaging_hull").set_value("known")
    [b for b in at.button if str(b.label) == "Compute"][0].click().run()
    assert_clean(at)
    fig = _images(at)
    assert fig["layout"]["title"]["text"] == "uploaded: disc.dcm: CT slice (RSP)"
    x, z = _xy(_hull_traces(fig)[0])
    r = np.hypot(x, z - 51.0)  # the image centred on the axis (0, 51) mm of its 102 mm box
    assert 19.0 < r.min() and r.max() < 20.0 + 2.0 * np.sqrt(2), (r.min(), r.max())
    # the same file again: the same saved file, no second entry
    assert uploads.ingest_ct_phantom("disc.dcm", dicom_files["disc.dcm"], root / "phantoms") == Path(picked)
    with pytest.raises(uploads.UploadError, match="over the upload limit"):
        uploads.ingest_ct_phantom("disc.dcm", dicom_files["disc.dcm"], root / "phantoms", max_bytes=100)


def test_volume_mode_offers_the_known_hull_and_no_upload(app_env):
    assert imaging_view.HULL_BY_MODE["volume"] == ("none", "known")  # carving needs a slice's projections
    assert imaging_view.uploaded_phantoms("volume", [(True, "/x/a.dcm")]) == ()
    assert imaging_view.uploaded_phantoms("ct", [(True, "/x/a.dcm"), (False, "bad"), (True, "/x/a.dcm")]) == (
        "/x/a.dcm",)
    assert imaging_view.phantom_slug("/x/a b.dcm") == "uploaded-a b" and imaging_view.phantom_slug("ctp404") == "ctp404"


def test_data_page_simulates_water_of_the_thickness_given(app_env):
    from ppnn.io.trackset import open_trackset

    app_settings, _ = app_env
    at = run_page("pages/1_Data.py")
    assert at.number_input(key="data_sim_thickness_mm").value == 200.0  # the default is unchanged
    at.number_input(key="data_sim_thickness_mm").set_value(100.0)
    at.number_input(key="data_sim_protons").set_value(300)
    [b for b in at.button if str(b.label) == "Simulate"][0].click().run()
    assert_clean(at)
    name = "sim-water100mm-200MeV-full-n300-s1.h5"
    assert at.session_state["g_dataset"] == f"file:{name}"
    with open_trackset(app_settings.data_dir / name) as r:
        assert [(s["material"], s["thickness_mm"]) for s in r.meta.phantom["slabs"]] == [("G4_WATER", 100.0)]
        assert float(r.z_mm[-1]) == pytest.approx(100.0)  # the exit plane at 100 mm
    assert "100 mm" in [str(m.value) for m in at.metric]
