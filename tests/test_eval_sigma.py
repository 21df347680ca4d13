"""The one evaluation keeps the predicted sigmas of PPNN+-like estimators per depth and cut."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import CutDefinition
from ppnn.eval.evaluation import Evaluation, evaluate_cut_definitions, evaluate_trackset


class _SigmaLine:
    """Straight line between the endpoints, and a known sigma per track and depth (mm)."""

    name = "sigline"
    predicts_sigma = True
    track_fields = ("energy_out_MeV",)

    def __init__(self, z):
        self.z_mm = np.asarray(z, float)

    def _sig(self, a_in, e_out):
        depth = np.sin(np.pi * (self.z_mm[1:-1] - self.z_mm[0]) / (self.z_mm[-1] - self.z_mm[0]))
        return (0.2 + 0.01 * np.abs(np.asarray(a_in, float))[:, None] + 0.005 * (np.asarray(e_out) - 70)[:, None]
                ) * (0.5 + depth)[None, :]

    def predict_xy_sigma(self, f, *, out_x=None, out_y=None):
        t = (self.z_mm - self.z_mm[0]) / (self.z_mm[-1] - self.z_mm[0])
        x, y = f["x_mm"], f["y_mm"]
        px = x[:, :1] * (1 - t) + x[:, -1:] * t
        py = y[:, :1] * (1 - t) + y[:, -1:] * t
        return px, py, self._sig(x[:, 0], f["energy_out_MeV"]), self._sig(3 * y[:, 0], f["energy_out_MeV"])

    def predict_xy(self, f, *, out_x=None, out_y=None):
        return self.predict_xy_sigma(f)[:2]

    def metadata(self):
        return {"method": self.name}


def _tracks(n=1500, p=31, seed=0):
    rng = np.random.default_rng(seed)
    z = np.linspace(0.0, 200.0, p)
    th = rng.normal(0, 0.03, (n, 2))
    ph = rng.normal(0, 0.03, (n, 2))
    x = np.cumsum(rng.normal(0, 0.3, (n, p)), axis=1) + rng.normal(0, 5, (n, 1))
    y = np.cumsum(rng.normal(0, 0.3, (n, p)), axis=1) + rng.normal(0, 5, (n, 1))
    return SimpleNamespace(z_mm=z, x_mm=x.astype(np.float32), y_mm=y.astype(np.float32),
                           theta_in_rad=th[:, 0].astype(np.float32), theta_out_rad=th[:, 1].astype(np.float32),
                           phi_in_rad=ph[:, 0].astype(np.float32), phi_out_rad=ph[:, 1].astype(np.float32),
                           energy_in_MeV=np.full(n, 200.0, np.float32),
                           energy_out_MeV=rng.normal(80.0, 2.0, n).astype(np.float32), meta=None)


def test_sigma_curve_is_the_rms_and_mean_sigma_of_the_kept_tracks():
    ts = _tracks()
    est = _SigmaLine(ts.z_mm)
    ev = evaluate_trackset(ts, {"sigline": est}, seed=1, n_boot=4, chunk=400)
    _, _, sx, sy = est.predict_xy_sigma({"x_mm": ts.x_mm, "y_mm": ts.y_mm, "energy_out_MeV": ts.energy_out_MeV})
    for k in (None, 1.0, 2.0):
        keep = ev.kept_mask(ev.k_effective(k))
        rms, mean = ev.sigma_curve("sigline", k)
        assert np.isnan(rms[0]) and np.isnan(rms[-1]) and np.isnan(mean[-1])
        want_rms = np.sqrt(0.5 * (sx[keep] ** 2 + sy[keep] ** 2).mean(axis=0))
        want_mean = 0.5 * (sx[keep] + sy[keep]).mean(axis=0)
        np.testing.assert_allclose(rms[1:-1], want_rms, rtol=1e-10)
        np.testing.assert_allclose(mean[1:-1], want_mean, rtol=1e-10)
    with pytest.raises(PPNNError, match="no predicted uncertainty"):
        ev.sigma_curve("other", None)


def test_per_projection_groups_and_merging_keep_the_sigmas():
    ts = _tracks(seed=3)
    est = _SigmaLine(ts.z_mm)
    study = CutDefinition("core", "study")
    evs = evaluate_cut_definitions(ts, {"sigline": est}, (CutDefinition("core", "all"), study), seed=1, n_boot=0)
    ev = evs[study]
    _, _, sx, sy = est.predict_xy_sigma({"x_mm": ts.x_mm, "y_mm": ts.y_mm, "energy_out_MeV": ts.energy_out_MeV})
    kx, ky = ev.kept_mask(2.0, "x"), ev.kept_mask(2.0, "y")
    assert kx.sum() != ky.sum()  # the x and y projections are cut apart
    pooled = np.concatenate([sx[kx], sy[ky]])
    rms, mean = ev.sigma_curve("sigline", 2.0)
    np.testing.assert_allclose(rms[1:-1], np.sqrt((pooled ** 2).mean(axis=0)), rtol=1e-10)
    np.testing.assert_allclose(mean[1:-1], pooled.mean(axis=0), rtol=1e-10)
    # a method without sigmas merged with one that has them: the sigmas survive the merge
    plain = SimpleNamespace(z_mm=ts.z_mm, name="line", metadata=dict, track_fields=("energy_out_MeV",),
                            predict_xy=lambda f, out_x=None, out_y=None: est.predict_xy(f))
    ev2 = evaluate_trackset(ts, {"line": plain}, seed=1, n_boot=0, cut=study)
    merged = Evaluation.merge([ev2, ev])
    assert merged.methods == ("line", "sigline") and set(merged.sigma_sq_sum) == {"sigline"}
    np.testing.assert_array_equal(merged.sigma_curve("sigline", 2.0)[0], rms)
