"""The Imaging page under AppTest with tiny sizes, and its view helpers.

The page is a thin layer: ``ppnn.app.imaging_view`` calls ``ppnn.imaging`` and
``ppnn.analysis.imaging_figures``; ``ppnn.app.cached`` caches them on the widget values.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from appenv import assert_clean, run_page

from ppnn.app import imaging_view, settings, state
from ppnn.core.errors import PPNNError
from ppnn.imaging.radiograph import read_radiograph

ROOT = Path(__file__).resolve().parents[1]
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



def test_imaging_is_registered():
    assert ("12_Imaging.py", "Imaging", None, "Figures") in state.PAGE_TABLE
    assert settings.AppSettings.from_env({"PPNN_APP_IMAGING_PROTONS": "2000"}).imaging_protons == 2000
    with pytest.raises(PPNNError, match="PPNN_APP_IMAGING_PROTONS"):
        settings.AppSettings.from_env({"PPNN_APP_IMAGING_PROTONS": "10"})


def test_radiograph_page_shows_images_profile_and_mtf(app_env):
    at = run_page(PAGE)
    assert_clean(at)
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
    assert_clean(at)
    after = json.loads(at.get("plotly_chart")[2].proto.spec)
    assert after["layout"]["title"]["text"] == "Profile along x at y = -4.75 mm"
    assert [t["name"] for t in after["data"]] == [t["name"] for t in before["data"]]  # truth and each method
    assert keys


def test_phantom_list_follows_the_mode_and_images_wait_for_compute(app_env):
    at = run_page(PAGE, {"imaging_methods": ["slp"], "imaging_protons": 1000})
    assert_clean(at)
    assert at.selectbox(key="imaging_phantom").options == list(imaging_view.PHANTOMS_BY_MODE["radiograph"])
    title = json.loads(at.get("plotly_chart")[0].proto.spec)["layout"]["title"]["text"]
    assert title == "resolution_d100: radiograph (WEPL)"
    at.radio(key="imaging_mode").set_value("ct").run()
    assert_clean(at)
    # a newcomer's first CT is of the CTP404, not of the radiograph's bar pattern
    assert at.selectbox(key="imaging_phantom").value == "ctp404"
    assert at.selectbox(key="imaging_phantom").options[:3] == ["ctp404", "ctp404-air", "spiral-rods"]
    # the shown images stay those of the last Compute until the form is submitted
    assert json.loads(at.get("plotly_chart")[0].proto.spec)["layout"]["title"]["text"] == title


def test_ct_page_shows_rsp_table(app_env):
    at = run_page(PAGE, {"imaging_mode": "ct", "imaging_phantom": "ctp404", "imaging_methods": ["slp", "mlp"],
               "imaging_protons": 2000, "imaging_angles": 4})
    assert_clean(at)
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


# ---------------------------------------------------------------- CT volume
#: a tiny volume: 41 x 2 x 41 voxels of 4 mm, 4 angles
TINY_VOLUME = ("ctp404", ("slp", "mlp"), 2000, 4, 2, 5)


@pytest.fixture(scope="module")
def tiny_volume():
    from ppnn.app import volume_view

    return volume_view.run_volume(*TINY_VOLUME)


def test_volume_is_the_librarys_volume_of_each_method(tiny_volume):
    """The page's volume is make_volume of each method (the function behind ppnn ct --volume) with the
    page's sizes: the same protons binned along each path."""
    from ppnn.app import volume_view
    from ppnn.imaging.volume import make_volume

    assert list(tiny_volume["volumes"]) == ["slp", "mlp"]
    cfg = volume_view.volume_config("ctp404", 2000, 4, 2, 5)
    assert cfg.n_v == 2 and cfg.y_range_mm == (-4.0, 4.0) and cfg.ct.pixel_mm == volume_view.VOLUME_VOXEL_MM
    alone = make_volume(dataclasses.replace(cfg, ct=dataclasses.replace(cfg.ct, method="mlp")))
    np.testing.assert_array_equal(tiny_volume["volumes"]["mlp"].rsp, alone.rsp)
    assert tiny_volume["volumes"]["mlp"].rsp.shape == (41, 2, 41)
    with pytest.raises(PPNNError, match="slices"):
        volume_view.volume_config("ctp404", 2000, 4, 0, 5)
    with pytest.raises(PPNNError, match="estimator"):
        volume_view.run_volume("ctp404", (), 2000, 4, 2, 5)


def test_cone_beam_depth_binned_volume_is_the_librarys(tmp_path):
    """The page's cone beam is a point source VOLUME_SOURCE_DISTANCE_MM upstream, its depth binning the
    library's: the same bytes as make_volume of that config; the caption names both; a bad beam: one line."""
    from ppnn.app import volume_view
    from ppnn.imaging.volume import make_volume

    cfg = volume_view.volume_config("ctp404-3d", 2000, 4, 2, 5, beam="cone", binning="depth")
    assert cfg.source_distance_mm == volume_view.VOLUME_SOURCE_DISTANCE_MM == 1000.0 and cfg.binning == "depth"
    res = volume_view.run_volume("ctp404-3d", ["mlp"], 2000, 4, 2, 5, beam="cone", binning="depth")
    alone = make_volume(cfg)
    np.testing.assert_array_equal(res["volumes"]["mlp"].rsp, alone.rsp)
    cap = volume_view.volume_caption(res)
    assert "cone beam (source 1000 mm from the axis), binning depth" in cap, cap
    parallel = volume_view.run_volume("ctp404-3d", ["mlp"], 2000, 4, 2, 5)
    assert "parallel beam, binning axis" in volume_view.volume_caption(parallel)
    assert not np.array_equal(parallel["volumes"]["mlp"].rsp, alone.rsp)
    with pytest.raises(PPNNError, match="beam: expected one of parallel, cone"):
        volume_view.volume_config("ctp404-3d", 2000, 4, 2, 5, beam="fan")


def test_head_volume_needs_the_hull_and_takes_the_librarys_with_it():
    """The 3-D FORBILD head (230 MeV, its 256 mm box) as a page volume: with the known hull the
    library's volume of that config, bytes equal, the caption says so; without it the water MLP over the
    whole box is refused in one line; carve is not offered for a volume."""
    from ppnn.app import imaging_view, volume_view
    from ppnn.imaging.volume import make_volume

    assert imaging_view.HULL_BY_MODE["volume"] == ("none", "known")
    cfg = volume_view.volume_config("forbild-head-3d", 3000, 4, 2, 5, hull="known")
    assert cfg.ct.energy_MeV == 230.0 and cfg.ct.hull == "known" and cfg.ct.field_half_mm == 128.0
    res = volume_view.run_volume("forbild-head-3d", ["mlp", "ppnn"], 3000, 4, 2, 5, hull="known")
    assert list(res["volumes"]) == ["mlp"] and "no path model on a hull segment" in res["left_out"]["ppnn"]
    np.testing.assert_array_equal(res["volumes"]["mlp"].rsp, make_volume(cfg).rsp)
    assert res["volumes"]["mlp"].rsp.shape == (65, 2, 65)  # the +-128 mm field in 4 mm voxels, odd about the axis
    assert "hull known (" in volume_view.volume_caption(res)
    with pytest.raises(PPNNError, match="no chosen path estimator works here: MLP: .*256 mm"):
        volume_view.run_volume("forbild-head-3d", ["mlp"], 3000, 4, 2, 5)
    with pytest.raises(PPNNError, match="hull: expected one of none, known"):
        volume_view.volume_config("forbild-head-3d", 3000, 4, 2, 5, hull="carve")


def test_volume_mha_download_reads_back_with_itk(tiny_volume, tmp_path):
    """The downloaded bytes are a MetaImage that ITK reads as the volume: array, spacing, origin."""
    import itk

    from ppnn.app import volume_view

    vol = tiny_volume["volumes"]["mlp"]
    assert volume_view.export_images(tiny_volume) == ["slp", "mlp", "slp-sart", "mlp-sart", "truth"]
    for image, array in (("mlp", vol.rsp), ("mlp-sart", vol.extra["rsp_sart"]), ("truth", vol.rsp_true)):
        data = volume_view.mha_bytes(tiny_volume, image)
        assert data.startswith(b"ObjectType = Image")
        path = tmp_path / f"{image}.mha"
        path.write_bytes(data)
        img = itk.imread(str(path))
        np.testing.assert_array_equal(itk.GetArrayFromImage(img), array.astype(np.float32))
        assert tuple(img.GetSpacing()) == (4.0, 4.0, 4.0)
        # the first voxel's centre (x, y, z): the field's corner, the lower slice, the depth of its corner
        assert tuple(img.GetOrigin()) == (-80.0, -2.0, 20.0)
        assert tuple(img.GetOrigin()) == (vol.x_centres_mm[0], vol.y_centres_mm[0], vol.z_centres_mm[0])
    assert volume_view.export_label("mlp-sart") == "MLP (SART)"
    with pytest.raises(PPNNError, match="no volume"):
        volume_view.mha_bytes(tiny_volume, "csp")


def test_volume_mode_shows_slices_and_error_with_a_moving_cursor(app_env):
    at = run_page(PAGE, {"imaging_mode": "volume", "imaging_phantom": "ctp404", "imaging_methods": ["slp", "mlp"],
               "imaging_vol_protons": 2000, "imaging_vol_angles": 4, "imaging_vol_slices": 2, "imaging_seed": 5})
    assert_clean(at)
    charts = [json.loads(c.proto.spec) for c in at.get("plotly_chart")]
    assert len(charts) == 2  # slices (truth, SLP, MLP) and error (SLP, MLP)
    assert [len(c["data"]) for c in charts] == [9, 6]
    titles = [a["text"] for a in charts[0]["layout"]["annotations"]]
    assert "MLP: sagittal, x = 0.0 mm" in titles and "truth: axial, y = 2.0 mm" in titles
    labels = {b.proto.label for b in at.get("download_button")}
    assert {"⬇ PNG", "⬇ CSV", "⬇ MetaImage"} <= labels, labels
    before = charts[0]["layout"]["coloraxis2"]
    at.slider(key="imaging_vol_x_mm").set_value(-40.0).run()
    at.slider(key="imaging_vol_z_mm").set_value(60.0).run()
    assert_clean(at)
    after = json.loads(at.get("plotly_chart")[0].proto.spec)
    titles = [a["text"] for a in after["layout"]["annotations"]]
    assert "MLP: sagittal, x = -40.0 mm" in titles and "SLP: coronal, z = 60.0 mm" in titles
    assert after["layout"]["coloraxis2"]["cmin"] == before["cmin"]  # the volume's range, not the slice's
    cursor = {(s["xref"], s["name"]): s["x0"] for s in after["layout"]["shapes"] if s["x0"] == s["x1"]}
    assert cursor[("x", "cursor x")] == -40.0
    # back to a CT slice: nothing is computed until Compute
    at.radio(key="imaging_mode").set_value("ct").run()
    assert_clean(at)
    assert not at.get("plotly_chart") and "Press Compute" in at.info[0].value
