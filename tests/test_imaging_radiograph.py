"""Radiographs along estimated paths (ppnn.imaging.radiograph) and the ``ppnn radiograph`` command."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.cli.main import main
from ppnn.core.errors import PhysicsConfigError
from ppnn.imaging.fom import mtf10_lp_cm, mtf_from_esf, radiograph_edge_esf
from ppnn.imaging.radiograph import RadiographConfig, make_radiograph, read_radiograph, write_radiograph


@pytest.fixture(scope="module")
def rads() -> dict:
    kw = dict(depth_mm=100.0, n_protons=40_000, seed=4, physics="em", field_x_mm=(-30.0, -10.0),
              field_y_mm=(-1.0, 1.0), pixel_mm=1.0, profile_bin_mm=0.25)
    return {m: make_radiograph(RadiographConfig("resolution_d100", m, **kw)) for m in ("true", "slp", "mlp")}


def test_radiograph_matches_the_truth_away_from_the_edge(rads: dict) -> None:
    for m, r in rads.items():
        assert r.wepl_mm.shape == r.wepl_true_mm.shape == (2, 20)
        flat_al = r.wepl_mm[:, 2:6]  # x in [-28, -24]: behind 10 mm of Al (edge at -20)
        flat_w = r.wepl_mm[:, 15:19]  # x in [-15, -11]: water only
        # WEPL per proton ~3 mm wide; ~200 protons per pixel: means within 0.5 mm of the truth
        assert np.nanmax(np.abs(flat_al - r.wepl_true_mm[:, 2:6])) < 0.6, m
        assert np.nanmax(np.abs(flat_w - 200.0)) < 0.6, m
        assert r.wepl_true_mm[0, 3] == pytest.approx(200.0 + 10.0 * (2.126 - 1.0), abs=0.05)


def test_true_path_resolves_the_edge_better_than_slp(rads: dict) -> None:
    mtf10 = {}
    for m, r in rads.items():
        x, esf = radiograph_edge_esf(r.profile_x_mm, r.profile_wepl_mm, -20.0, 8.0)
        f, mtf = mtf_from_esf(x, esf)
        mtf10[m] = mtf10_lp_cm(f, mtf)
    # SLP at mid-depth blurs by its ~1.5 mm error, MLP by ~0.5 mm; the true path only by the 0.25 mm bins
    assert mtf10["true"] > mtf10["mlp"] > mtf10["slp"], mtf10


def test_radiograph_file_round_trip(rads: dict, tmp_path) -> None:
    r = rads["mlp"]
    back = read_radiograph(write_radiograph(tmp_path / "r.h5", r))
    np.testing.assert_array_equal(back.wepl_mm, r.wepl_mm)
    assert back.pixel_mm == 1.0 and back.meta["seed"] == 4 and back.meta["config"]["method"] == "mlp"


def test_bad_radiograph_input_is_one_line_and_writes_nothing(tmp_path, capsys) -> None:
    out = tmp_path / "r.h5"
    for argv in (["--depth-mm", "250"], ["--phantom", "nope"], ["--method", "bogus"], ["--protons", "0"]):
        assert main(["radiograph", *argv, "--protons" if "--protons" not in argv else "--seed", "10", "--out", str(out),
                     "--no-progress"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("ppnn radiograph: error:") and "\n" not in err
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(PhysicsConfigError, match="pixel"):
        RadiographConfig("resolution_d100", field_x_mm=(0.0, 0.1))
