"""Headless report: every figure from synthetic evaluations; graceful skips."""

from __future__ import annotations

import argparse
import json
from types import SimpleNamespace

import numpy as np
import pandas as pd

from ppnn.eval.evaluation import evaluate_trackset
from ppnn.analysis.history import history_table
from ppnn.analysis.report import ReportInputs, build_report, write_report


class _Line:
    def __init__(self, z, bend=0.0):
        self.z_mm, self.bend, self.name = np.asarray(z, float), bend, "line"

    def predict(self, x_in, th_in, x_out, th_out, *, out=None):
        t = (self.z_mm - self.z_mm[0]) / (self.z_mm[-1] - self.z_mm[0])
        return (x_in[:, None] * (1 - t) + x_out[:, None] * t
                + self.bend * (t * (1 - t))[None, :] * (np.asarray(th_out) - np.asarray(th_in))[:, None])

    def metadata(self):
        return {"method": "line", "bend": self.bend}


def _tracks(n, seed):
    rng = np.random.default_rng(seed)
    z = np.linspace(0.0, 200.0, 51)
    out = {}
    for ax, ang in (("x", "theta"), ("y", "phi")):
        th = np.cumsum(rng.normal(0, 0.004, (n, z.size)), axis=1)
        kink = rng.random(n) < 0.1
        th[kink, 30:] += rng.normal(0, 0.05, kink.sum())[:, None]
        x = np.concatenate([np.zeros((n, 1)), np.cumsum(th[:, :-1], axis=1) * 4.0], axis=1)
        out[f"{ax}_mm"] = x.astype(np.float32)
        out[f"{ang}_in_rad"] = th[:, 0].astype(np.float32)
        out[f"{ang}_out_rad"] = th[:, -1].astype(np.float32)
    return SimpleNamespace(z_mm=z, energy_out_MeV=rng.normal(90, 2, n).astype(np.float32), meta=None, **out)


def test_build_and_write_report_tables_only(tmp_path):
    evs, ts_full, ests_full = {}, None, None
    for name, seed in (("water200_em", 1), ("water200_full", 2), ("water230_full", 3), ("slab230_full", 4)):
        ts = _tracks(3000, seed)
        ests = {"mlp": _Line(ts.z_mm), "ppnn": _Line(ts.z_mm, bend=60.0)}
        evs[name] = evaluate_trackset(ts, ests, dataset=name, seed=0, n_boot=8)
        if name == "water200_full":
            ts_full, ests_full = ts, ests
    inputs = ReportInputs(evaluations=evs, tracks={"water200_full": ts_full},
                          estimators={"water200_full": ests_full},
                          histories={"ppnn-water200-full": history_table([1.0, 0.5], [1.2, 0.6])},
                          bench={"n_tracks": 1000, "methods": {"mlp": {"min_s": 1, "median_s": 1, "max_s": 1}}})
    res = build_report(inputs, seed=3)
    ids = [it.figure_id for it in res.items]
    assert ids == ["fig-rmse", "fig-ppnn-hist", "fig-delta", "fig-delta-error-a", "fig-delta-error-b",
                   "fig-delta-rmse", "fig-examples-a", "fig-examples-b", "fig-second-der", "fig-230mev", "sec-times"]
    assert res.skipped == {}
    written = write_report(res, tmp_path, formats=())
    assert (tmp_path / "index.md").exists() and (tmp_path / "index.html").exists()
    keys = json.loads((tmp_path / "key_numbers.json").read_text())
    summ = pd.read_csv(tmp_path / "fig-rmse-summary.csv")
    ref = evs["water200_full"].summary()
    got = summ[(summ["dataset"] == "water200_full")].reset_index(drop=True)
    assert np.allclose(got["mean_rmse_mm"], ref["mean_rmse_mm"])
    assert len(keys["rmse_summary"]) == 16
    ex = pd.read_csv(tmp_path / "fig-examples-b.csv")
    assert ex["group"].nunique() == 5 and set(ex["method"]) == {"true", "mlp", "ppnn"}
    assert "Mean RMSE" in (tmp_path / "index.md").read_text()
    assert len(written) > 20


def test_report_command_degrades_gracefully(tmp_path, capsys):
    from ppnn.cli import report_command

    parser = argparse.ArgumentParser()
    report_command.add_arguments(parser)
    args = parser.parse_args(["--out", str(tmp_path / "rep"), "--data-dir", str(tmp_path / "none"),
                              "--model-dir", str(tmp_path / "nomodels"), "--no-simulate", "--formats", "none",
                              "--no-progress"])
    assert report_command.run(args) == 0
    md = (tmp_path / "rep" / "index.md").read_text()
    assert "Skipped figures" in md and "fig-230mev" in md and "fig-ppnn-hist" in md
    assert (tmp_path / "rep" / "sec-times.csv").exists()  # the study's numbers still shown
    err = capsys.readouterr().err
    assert "skipped fig-rmse" in err


def test_report_has_the_dose_figure_with_the_studys_answer(tmp_path):
    import dosefix

    res_in = dosefix.results()
    inputs = ReportInputs(evaluations={}, dose=res_in)
    res = build_report(inputs, seed=0)
    assert "fig-dose" in [it.figure_id for it in res.items]
    write_report(res, tmp_path, formats=())
    keys = json.loads((tmp_path / "key_numbers.json").read_text())
    assert keys["dose_answer"] == res_in["answer"]
    want = {(r["method"], r["policy"]): r["dose_needed_mGy"]["mean"] for r in res_in["summary"]["rows"]}
    got = pd.read_csv(tmp_path / "fig-dose.csv")
    assert set(zip(got["method"], got["policy"])) == set(want)
    assert "Dose: RSP noise at matched resolution" in (tmp_path / "index.md").read_text()
