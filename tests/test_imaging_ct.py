"""CT slices along estimated paths (ppnn.imaging.ct): back-projection against scikit-image, a small scan."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.transform import iradon

from ppnn.cli.main import main
from ppnn.imaging.ct import CTConfig, make_ct, read_ct, write_ct
from ppnn.imaging.distance_driven import dd_backproject, ramp_filter
from ppnn.sim.voxel_phantom import object_to_beam


def _disc_sinogram(n: int, du: float, angles: np.ndarray, cz: float) -> np.ndarray:
    u = (np.arange(n) - (n - 1) / 2) * du
    s = np.zeros((n, angles.size))
    for k, a in enumerate(angles):
        ub, _ = object_to_beam(np.array([8.0]), np.array([cz - 6.0]), a, (0.0, cz))
        d = u - ub[0]
        s[:, k] = 2 * 0.7 * np.sqrt(np.maximum(25.0 - d * d, 0.0))  # disc r = 5 mm, value 0.7
    return s


@pytest.mark.parametrize("filter_name", ["ramp", "shepp-logan"])
def test_distance_driven_fbp_of_straight_rays_equals_skimage_iradon(filter_name: str) -> None:
    n, du, cz = 81, 0.5, 100.0
    ang = 2 * np.pi * np.arange(90) / 90
    sino = _disc_sinogram(n, du, ang, cz)
    u = (np.arange(n) - (n - 1) / 2) * du
    planes = np.linspace(0.0, 200.0, 201)
    img = np.zeros((n, n))
    for k, a in enumerate(ang):  # the same projection at every depth: straight rays
        q = np.repeat(sino[:, k][None, :], planes.size, axis=0)
        img += dd_backproject(ramp_filter(q, du, filter_name), planes, u, a, u, cz + u, (0.0, cz))
    img *= np.pi / ang.size
    ref = iradon(sino / du, theta=np.degrees(ang), filter_name=filter_name, circle=True)
    r0, c0 = int((n - 1) / 2 - 6 / du), int((n - 1) / 2 + 8 / du)
    assert img[r0, c0] == pytest.approx(ref[r0, c0], abs=2e-3)
    assert img[r0 - 3:r0 + 4, c0 - 3:c0 + 4].mean() == pytest.approx(0.7, abs=0.02)
    assert np.abs(img - ref).mean() < 5e-3


def test_small_ct_scan_runs_and_round_trips(tmp_path) -> None:
    cfg = CTConfig("ctp404", "slp", n_protons=24_000, n_angles=12, seed=2, physics="em", pixel_mm=2.0,
                   sart_iterations=1)  # fmt: skip
    ct = make_ct(cfg)
    n = cfg.n_u
    assert ct.rsp.shape == ct.rsp_true.shape == ct.extra["rsp_sart"].shape == (n, n)
    assert ct.sinogram_central.shape == (n, 12)
    water = ct.rsp_true == 1.0
    # 2000 protons per projection: noisy, but the water is 1 on average
    assert abs(float(np.median(ct.rsp[water])) - 1.0) < 0.05
    assert ct.meta["protons_kept"] <= ct.meta["protons_exited"] <= 24_000
    back = read_ct(write_ct(tmp_path / "ct.h5", ct))
    np.testing.assert_array_equal(back.rsp, ct.rsp)
    assert back.meta["config"]["n_angles"] == 12


def test_bad_ct_input_is_one_line(tmp_path, capsys) -> None:
    assert main(["ct", "--angles", "1", "--out", str(tmp_path / "c.h5"), "--no-progress"]) == 2
    assert "n_angles" in capsys.readouterr().err
    assert main(["ct", "--filter", "wiener", "--out", str(tmp_path / "c.h5"), "--no-progress"]) == 2
    assert list(tmp_path.iterdir()) == []
