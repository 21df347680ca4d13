"""The object's hull (ppnn.imaging.hull, ppnn.reco.segments): geometry against hand-computed points,
segment estimators against the plain ones, protons that miss, the CLI's refusals, a small CT."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ppnn.cli.main import main
from ppnn.core.errors import PPNNError
from ppnn.imaging.ct import CTConfig, make_ct_multi
from ppnn.imaging.fom import insert_rsp_table, mean_abs_rsp_error_percent
from ppnn.imaging.hull import Hull, HullPaths, carve_hull, hull_segments, phantom_hull
from ppnn.imaging.path_models import path_model
from ppnn.imaging.radiograph import RadiographConfig
from ppnn.reco.mlp import MLPEstimator
from ppnn.reco.mlp_coefficients import schulte_200MeV_water
from ppnn.reco.segments import segment_paths
from ppnn.sim.voxel_phantom import Box, VoxelPhantom, beam_to_object

SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])  # (x, z), counter-clockwise


def test_ellipse_chords_are_the_hand_computed_points() -> None:
    circle = Hull("ellipse", (0.0, 0.0), (10.0, 10.0))
    # horizontal line z = 3 from x = -20: x = +-sqrt(91); 45 degrees through the centre: +-10/sqrt(2)
    lo, hi, hit = circle.chord(np.array([-20.0, -20.0, 20.0]), np.array([3.0, -20.0, -30.0]),
                               np.array([1.0, 1.0, 0.0]), np.array([0.0, 1.0, 1.0]))
    np.testing.assert_allclose(lo[:2], [20 - math.sqrt(91), 20 - 10 / math.sqrt(2)], atol=1e-12)
    np.testing.assert_allclose(hi[:2], [20 + math.sqrt(91), 20 + 10 / math.sqrt(2)], atol=1e-12)
    assert hit.tolist() == [True, True, False]  # x = 20 only touches the circle
    ell = Hull("ellipse", (5.0, 100.0), (20.0, 10.0))
    # vertical line x = 15 (half-way to the edge in x): z = 100 +- 10 sqrt(3/4); a direction of length 2
    lo, hi, hit = ell.chord(np.array([15.0, 30.0]), np.array([0.0, 0.0]), np.array([0.0, 0.0]), np.array([2.0, 1.0]))
    np.testing.assert_allclose([lo[0], hi[0]], [(100 - 10 * math.sqrt(0.75)) / 2, (100 + 10 * math.sqrt(0.75)) / 2],
                               atol=1e-12)
    assert hit.tolist() == [True, False] and np.isnan(lo[1])


def test_polygon_chords_are_the_hand_computed_points() -> None:
    sq = Hull("polygon", vertices_mm=SQUARE)
    px, pz = np.array([-5.0, -5.0, -3.0, -3.0, 3.0]), np.array([0.5, -5.0, -1.5, 0.0, 0.0])
    dx, dz = np.array([2.0, 1.0, 1.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.5, 0.5, 1.0])
    lo, hi, hit = sq.chord(px, pz, dx, dz)
    # x from -5 by 2 per unit: inside for t in [2, 3]; the diagonal: [4, 6]; slope 1/2 from (-3, -1.5): x gives
    # [2, 4], z [1, 5] -> [2, 4]; from (-3, 0): x [2, 4], z [-2, 2] -> the corner (-1, 1) alone (touches, a
    # miss); the vertical line x = 3 misses
    np.testing.assert_allclose(lo[:3], [2.0, 4.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(hi[:3], [3.0, 6.0, 4.0], atol=1e-12)
    assert hit.tolist() == [True, True, True, False, False]
    with pytest.raises(PPNNError, match="counter-clockwise"):
        Hull("polygon", vertices_mm=SQUARE[::-1])


def test_polygon_of_a_circle_agrees_with_the_ellipse() -> None:
    a = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    poly = Hull("polygon", vertices_mm=np.stack([3 + 40 * np.cos(a), 7 + 40 * np.sin(a)], axis=1))
    circ = Hull("ellipse", (3.0, 7.0), (40.0, 40.0))
    rng = np.random.default_rng(3)
    args = (rng.uniform(-30, 30, 200), np.full(200, -100.0), rng.normal(0, 0.3, 200), np.ones(200))
    lp, hp, kp = poly.chord(*args)
    lc, hc, kc = circ.chord(*args)
    assert kp.tolist() == kc.tolist() and kc.sum() > 150
    np.testing.assert_allclose(lp[kc], lc[kc], atol=2e-3)  # a 4000-gon is within 40 (1 - cos(pi/4000)) mm
    np.testing.assert_allclose(hp[kc], hc[kc], atol=2e-3)


def test_hull_segments_at_an_angle_land_on_the_rotated_ellipse() -> None:
    ell = Hull("ellipse", (30.0, 100.0), (20.0, 10.0))
    # at 90 degrees about (0, 100) the object point (30, 100) appears at beam (0, 130), the x axis along z
    x = np.array([0.0, 5.0, -10.0, 50.0])
    th = np.array([0.0, 0.0, math.atan(10 / 130), 0.0])
    x_out = x + np.tan(th) * 200.0
    za, zb, hit = hull_segments(ell, x, th, x_out, th, angle_rad=math.pi / 2, center_mm=(0.0, 100.0),
                                z_in_mm=0.0, z_out_mm=200.0)
    assert hit.tolist() == [True, True, True, False]
    np.testing.assert_allclose([za[0], zb[0]], [110.0, 150.0], atol=1e-9)
    np.testing.assert_allclose([za[1], zb[1]], [130 - 20 * math.sqrt(0.75), 130 + 20 * math.sqrt(0.75)], atol=1e-9)
    assert (za[3], zb[3]) == (0.0, 200.0)
    # the slanted line's two points, taken back to the object frame, lie on the ellipse
    bx = x[2] + np.tan(th[2]) * np.array([za[2], zb[2]])
    ox, oz = beam_to_object(bx, np.array([za[2], zb[2]]), math.pi / 2, (0.0, 100.0))
    np.testing.assert_allclose(((ox - 30) / 20) ** 2 + ((oz - 100) / 10) ** 2, 1.0, atol=1e-12)
    assert za[2] < 130 < zb[2]


def _rows(x_in, th_in, x_out, th_out, e_out=150.0):
    n = len(x_in)
    z = np.zeros(n)
    return {"x_mm": np.stack([x_in, x_out], axis=1), "y_mm": np.stack([z, z + 1.0], axis=1),
            "theta_in_rad": np.asarray(th_in), "theta_out_rad": np.asarray(th_out), "phi_in_rad": z,
            "phi_out_rad": z + 0.005, "energy_in_MeV": z + 200.0, "energy_out_MeV": z + e_out}


@pytest.mark.parametrize("method", ["slp", "csp", "mlp", "mlp-reference"])
def test_hull_paths_equal_the_plain_paths_when_the_hull_is_the_whole_slab(method: str) -> None:
    planes = np.linspace(0.0, 200.0, 201)
    pm = path_model(method, planes, energy_MeV=200.0, thickness_mm=200.0, physics="full")
    slab = Hull("polygon", vertices_mm=np.array([[-500.0, -1.0], [500.0, -1.0], [500.0, 201.0], [-500.0, 201.0]]))
    rng = np.random.default_rng(1)
    n = 500
    rows = _rows(rng.normal(0, 30, n), rng.normal(0, 0.02, n), rng.normal(0, 30, n), rng.normal(0, 0.04, n),
                 rng.uniform(100, 150, n))
    hp = HullPaths(pm, slab, (0.0, 100.0))
    got_x, got_y = hp.positions(rows, 0.0, ("x", "y"))
    assert np.abs(got_x - pm.positions(rows, "x")).max() < 1e-9
    assert np.abs(got_y - pm.positions(rows, "y")).max() < 1e-9
    assert hp.protons_missing == 0 and hp.protons_seen == n


def test_segment_mlp_equals_the_plain_mlp_of_the_segment_alone() -> None:
    # a segment from 20 to 180 mm on 1 mm planes: the plain MLP built on those planes, fed the hull points
    c = schulte_200MeV_water()
    z = np.linspace(0.0, 200.0, 201)
    rng = np.random.default_rng(2)
    n = 300
    x_in, th_in, x_out, th_out = rng.normal(0, 20, n), rng.normal(0, .03, n), rng.normal(0, 20, n), rng.normal(0, .04, n)
    za, zb = np.full(n, 20.0), np.full(n, 180.0)
    got = segment_paths("mlp", z, x_in, th_in, x_out, th_out, za, zb, coefficients=c)
    xa, xb = x_in + np.tan(th_in) * 20.0, x_out - np.tan(th_out) * 20.0
    ref = MLPEstimator(z[20:181], c).predict(xa, th_in, xb, th_out)
    assert np.abs(got[:, 20:181] - ref).max() < 1e-9
    np.testing.assert_allclose(got[:, :21], x_in[:, None] + np.tan(th_in)[:, None] * z[None, :21], atol=1e-12)
    np.testing.assert_allclose(got[:, 180:], x_out[:, None] - np.tan(th_out)[:, None] * (200 - z[None, 180:]),
                               atol=1e-12)


def test_a_proton_that_misses_the_hull_is_counted_and_goes_straight() -> None:
    planes = np.linspace(0.0, 200.0, 201)
    pm = path_model("mlp", planes, energy_MeV=200.0, thickness_mm=200.0, physics="full")
    hp = HullPaths(pm, Hull("ellipse", (0.0, 100.0), (75.0, 75.0)), (0.0, 100.0))
    rows = _rows([0.0, 78.0, 90.0], [0.0, 0.0, 0.01], [1.0, 78.5, 91.0], [0.01, 0.0, 0.0])
    (xs,) = hp.positions(rows, 0.0)
    assert hp.protons_missing == 2 and hp.protons_seen == 3
    np.testing.assert_allclose(xs[1:], np.array([[78.0], [90.0]]) + np.array([[0.5], [1.0]]) * planes / 200.0,
                               atol=1e-12)
    assert np.all(xs[0, :26] == 0.0)  # straight in air (theta_in 0) up to the hull at z = 25
    assert hp.metadata()["protons_missing_hull"] == 2
    with pytest.raises(PPNNError, match="all 1 protons missed the hull"):
        lone = HullPaths(pm, hp.hull, (0.0, 100.0))
        lone.positions(_rows([90.0], [0.0], [90.0], [0.0]), 0.0)
        lone.check_crossed()


def test_known_hulls_of_the_phantoms_in_air() -> None:
    h = phantom_hull(CTConfig("ctp404-air", n_protons=10, n_angles=2).phantom)
    assert (h.kind, h.center_mm, h.semi_axes_mm) == ("ellipse", (0.0, 100.0), (75.0, 75.0))
    box = VoxelPhantom("box-in-air", 100.0, 1.0, "G4_AIR", (Box("G4_WATER", (5.0, 0.0, 50.0), (20.0, 1.0, 40.0)),),
                       (-50.0, 50.0))  # fmt: skip
    poly = phantom_hull(box)
    assert poly.kind == "polygon"
    np.testing.assert_allclose(np.sort(poly.vertices_mm, axis=0), [[-5.0, 30.0], [-5.0, 30.0], [15.0, 70.0],
                                                                   [15.0, 70.0]], atol=1e-9)
    with pytest.raises(PPNNError, match="not in air"):
        CTConfig("ctp404", n_protons=10, n_angles=2, hull="known")


def test_configs_validate_the_hull_and_record_it_only_when_used() -> None:
    cfg = CTConfig("ctp404-air", "slp", n_protons=10, n_angles=2)
    assert "hull" not in cfg.to_json_dict()  # none: the config (and output) of a run without the option
    assert CTConfig("ctp404-air", "csp", n_protons=10, n_angles=2, hull="known").to_json_dict()["hull"] == "known"
    with pytest.raises(PPNNError, match="ppnn has no model"):
        RadiographConfig("ctp404-air", "ppnn", hull="known")
    with pytest.raises(PPNNError, match="expected one of none, known"):
        RadiographConfig("ctp404-air", "mlp", hull="convex")
    assert "hull" not in RadiographConfig("ctp404-air").to_json_dict()


@pytest.mark.parametrize("command, extra, words", [
    ("ct", ["--method", "ppnn", "--hull", "known"], "methods that work: true, slp"),
    ("ct", ["--hull", "convex"], "expected one of none, known, carve"),
    ("radiograph", ["--hull", "carve"], "carves only its own lines"),
    ("ct", ["--hull", "carve", "--volume"], "hull carve: not for a volume"),
    ("radiograph", ["--method", "ppnn", "--hull", "known"], "methods that work: true, slp"),
    ("radiograph", ["--hull", "known", "--field-x-mm", "90", "100"], "contains no proton"),
])  # fmt: skip
def test_cli_refuses_a_hull_it_cannot_use_in_one_line(tmp_path, capsys, command, extra, words) -> None:
    out = tmp_path / "c.h5"
    what = ["--angles", "4"] if command == "ct" else []
    assert main([command, "--phantom", "ctp404-air", "--protons", "400", *what, *extra, "--out", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_small_ctp404_air_ct_with_the_known_hull_is_no_worse() -> None:
    res = {}
    for hull in ("none", "known"):
        cfg = CTConfig("ctp404-air", "mlp", n_protons=40_000, n_angles=24, seed=1, physics="em", pixel_mm=2.0,
                       sart_iterations=1, hull=hull)  # fmt: skip
        ct = make_ct_multi(cfg, ["mlp"])["mlp"]
        res[hull] = mean_abs_rsp_error_percent(insert_rsp_table(ct.rsp, ct.rsp_true, ct.x_centres_mm,
                                                                ct.z_centres_mm, cfg.phantom))
        if hull == "known":
            # the field (+-81 mm) is wider than the 75 mm body: the edge protons miss it
            assert 0.03 < ct.meta["protons_missing_hull"] / ct.meta["protons_exited"] < 0.12
            assert ct.meta["hull"]["semi_axes_mm"] == [75.0, 75.0]
    assert res["known"] <= res["none"] + 0.5, res


def test_space_carving_of_a_disc_hugs_it() -> None:
    # a disc r = 40 mm about (0, 100): the lines of 1 mm bins with |u| > 40 mm are air at every angle
    angles = 2 * np.pi * np.arange(36) / 36
    edges = np.arange(-60.0, 60.0 + 0.5, 1.0)
    air = np.broadcast_to(np.abs(0.5 * (edges[1:] + edges[:-1])) > 40.5, (36, edges.size - 1))
    px = np.arange(-59.5, 60.0, 1.0)
    hull = carve_hull(air, edges, angles, center_mm=(0.0, 100.0), x_mm=px, z_mm=100.0 + px)
    r = np.hypot(hull.vertices_mm[:, 0], hull.vertices_mm[:, 1] - 100.0)
    assert hull.kind == "polygon" and 40.0 <= r.min() and r.max() < 40.0 + 3.0
    a = np.linspace(0, 2 * np.pi, 90, endpoint=False)  # every line through the disc crosses the carved hull
    assert hull.chord(40 * np.cos(a) - 200 * np.sin(a), 100 + 40 * np.sin(a), np.sin(a), np.zeros(90) + 1e-9)[2].all()
    with pytest.raises(PPNNError, match="contains no proton"):
        carve_hull(np.ones_like(air), edges, angles, center_mm=(0.0, 100.0), x_mm=px, z_mm=100.0 + px)


def test_cli_ct_with_a_carved_hull_records_it(tmp_path) -> None:
    import h5py

    out = tmp_path / "c.h5"
    assert main(["ct", "--phantom", "ctp404-air", "--protons", "8000", "--angles", "8", "--pixel-mm", "4",
                 "--physics", "em", "--sart-iterations", "1", "--hull", "carve", "--out", str(out),
                 "--no-progress"]) == 0
    with h5py.File(out) as f:
        meta = json.loads(f.attrs["meta"])
        assert f.attrs["hull"] == "carve"
    v = np.asarray(meta["hull"]["vertices_mm"])
    # the 75 mm body seen along 4 line directions (an octagon) on 4 mm bins: its air starts at the bin
    # edge 78 mm; 4 mm pixels add up to 2 sqrt(2) mm at a corner
    r = np.hypot(v[:, 0], v[:, 1] - 100.0)
    assert 75.0 <= r.min() and r.max() < 78.0 / math.cos(math.pi / 8) + 2 * math.sqrt(2)
    assert 0 < meta["protons_missing_hull"] < 8000 and meta["config"]["hull"] == "carve"


def test_learned_path_on_the_hull_with_a_zero_correction_is_the_segment_mlp(tmp_path) -> None:
    from ppnn.nn.segment_net import SegmentNet, SegmentNetConfig, save_segment_model

    model = save_segment_model(tmp_path / "seg", SegmentNet(SegmentNetConfig(hidden=(8,))),
                               {"name": "seg", "physics": "full", "energy_range_MeV": [150.0, 250.0]})
    cts = {}
    for m in ("mlp", "ppnn-plus"):
        cfg = CTConfig("ctp404-air", m, n_protons=6000, n_angles=8, seed=3, physics="em", pixel_mm=4.0,
                       sart_iterations=1, hull="known", model=str(model) if m == "ppnn-plus" else None)
        cts[m] = make_ct_multi(cfg, [m])[m]
    a, b = cts["mlp"], cts["ppnn-plus"]
    assert b.meta["hull"]["semi_axes_mm"] == [75.0, 75.0]
    assert b.meta["protons_missing_hull"] == a.meta["protons_missing_hull"] > 0
    # the same protons, the same air lines; inside, two water MLPs (built-in Schulte vs the CSDA fit) agree
    # to a few um, so the images differ by far less than their noise
    noise = float(np.std(a.rsp[np.abs(a.rsp_true - 1.0) < 0.02]))
    assert float(np.max(np.abs(a.rsp - b.rsp))) < 0.2 * noise
