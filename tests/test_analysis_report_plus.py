"""The report's PPNN+ figures: efficiency curves with their table, the reliability diagram."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pandas as pd

from ppnn.analysis.report import ReportInputs, build_report, write_report
from ppnn.eval.calibration import ONE_SIGMA, calibration
from ppnn.eval.efficiency import efficiency_curves
from ppnn.eval.evaluation import evaluate_trackset


class _Noisy:
    """Truth plus a known Gaussian error per track (sigma from the exit energy): a calibrated sigma."""

    name = "noisy"
    predicts_sigma = True
    track_fields = ("energy_out_MeV",)

    def __init__(self, ts):
        self.ts, self.z_mm = ts, ts.z_mm

    def predict_xy_sigma(self, f, *, out_x=None, out_y=None):
        idx = self.ts.lookup(f["energy_out_MeV"])  # the block's rows, by their (unique) exit energies
        s = self.ts.sig[idx]
        return (f["x_mm"] + self.ts.ex[idx], f["y_mm"] + self.ts.ey[idx], s[:, 1:-1], s[:, 1:-1])

    def predict_xy(self, f, *, out_x=None, out_y=None):
        return self.predict_xy_sigma(f)[:2]

    def metadata(self):
        return {"method": self.name}


def _tracks(n=4000, p=21, seed=0):
    rng = np.random.default_rng(seed)
    z = np.linspace(0, 200, p)
    e = np.sort(rng.uniform(60, 100, n)).astype(np.float32)
    e = np.unique(e)
    n = e.size
    sig = (0.2 + 0.02 * (e[:, None] - 60)) * np.ones((1, p))
    sig[:, [0, -1]] = 0.0
    ex = rng.standard_normal((n, p)) * sig
    ey = rng.standard_normal((n, p)) * sig
    x = np.cumsum(rng.normal(0, 0.3, (n, p)), axis=1).astype(np.float32)
    y = np.cumsum(rng.normal(0, 0.3, (n, p)), axis=1).astype(np.float32)
    ts = SimpleNamespace(z_mm=z, x_mm=x, y_mm=y, energy_out_MeV=e, meta=None, sig=sig, ex=ex, ey=ey,
                         theta_in_rad=np.zeros(n, np.float32), theta_out_rad=rng.normal(0, .03, n).astype(np.float32),
                         phi_in_rad=np.zeros(n, np.float32), phi_out_rad=rng.normal(0, .03, n).astype(np.float32),
                         energy_in_MeV=np.full(n, 200, np.float32))
    ts.lookup = lambda v: np.searchsorted(e, v)
    return ts


def test_report_has_the_efficiency_table_and_the_reliability_diagram(tmp_path):
    ts = _tracks()
    est = _Noisy(ts)
    ev = evaluate_trackset(ts, {"ppnn-plus": est}, dataset="water200_full", n_boot=4)
    curves = efficiency_curves(ts, {"ppnn-plus": est}, [("ppnn-plus", "sigma"), ("ppnn-plus", "core")], n_boot=4)
    cal = calibration(ts, est, method="ppnn-plus", dataset="water200_full")
    res = build_report(ReportInputs(evaluations={"water200_full": ev}, efficiency=curves,
                                    calibrations={"water200_full": cal}))
    ids = [it.figure_id for it in res.items]
    assert "fig-efficiency" in ids and "fig-reliability" in ids and "fig-rmse" in ids
    write_report(res, tmp_path, formats=())
    summ = pd.read_csv(tmp_path / "fig-efficiency-summary.csv")
    # with every proton kept both filters give the same mean RMSE: the evaluation's
    assert np.allclose(summ["100% kept (mm)"], ev.summary((None,))["mean_rmse_mm"].iloc[0], rtol=1e-5)
    # the learned filter (the true sigma here) beats the k-sigma cut at 90 % kept
    by = dict(zip(summ["filter"], summ["90% kept (mm)"]))
    assert by["own predicted uncertainty"] < by["k-sigma cut (core sigma)"]
    keys = json.loads((tmp_path / "key_numbers.json").read_text())
    one = keys["one_sigma_coverage"]["water200_full"]
    assert abs(one["mean"] - ONE_SIGMA) < 0.02  # a calibrated sigma covers 68.3 %
    assert "fig-reliability.csv" in (tmp_path / "index.md").read_text()
