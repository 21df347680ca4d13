"""The learned-path / MLP ratio figure of the held-out segment benchmark: its curves are the ratios
of the cases' RMSE curves, computed here independently."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.analysis.segment_figures import normalised_depth, segment_ratio_figure, segment_ratios
from ppnn.core.errors import PPNNError


def _case(name: str, kind: str, depth: list[float], rng: np.random.Generator) -> dict:
    n = len(depth)
    rm = {k: (0.2 + rng.random(n)).tolist() for k in ("mlp", "learned", "mlp_cut", "learned_cut")}
    return {"case": name, "kind": kind, "depth": depth, "rmse_mm": rm}


def test_figure_traces_are_the_ratios_per_normalised_depth():
    rng = np.random.default_rng(3)
    water = _case("water-50", "water", [float(d) for d in range(1, 50)], rng)
    obj = _case("ctp404-air", "object", [0.05 + 0.1 * i for i in range(10)], rng)
    fig = segment_ratio_figure([water, obj])
    assert len(fig.data) == 4  # two cases x (no cut, cut)
    by = {(t.name, t.xaxis): t for t in fig.data}
    w0 = by[("water-50", "x")]
    np.testing.assert_allclose(w0.x, np.arange(1, 50) / 50.0)  # planes 1..49 mm of 50 mm
    np.testing.assert_allclose(w0.y, np.divide(water["rmse_mm"]["learned"], water["rmse_mm"]["mlp"]))
    o3 = by[("ctp404-air", "x2")]
    np.testing.assert_allclose(o3.x, obj["depth"])
    np.testing.assert_allclose(o3.y, np.divide(obj["rmse_mm"]["learned_cut"], obj["rmse_mm"]["mlp_cut"]))
    goals = sorted(s.y0 for s in fig.layout.shapes)
    assert goals == [1.0, 1.01]


def test_bad_cases_are_one_line_errors():
    with pytest.raises(PPNNError, match="no case"):
        segment_ratio_figure([])
    with pytest.raises(PPNNError, match="rmse_mm\\['learned_cut'\\]"):
        segment_ratios({"case": "c", "depth": [0.5], "rmse_mm": {"learned": [1.0], "mlp": [1.0]}}, cut=True)
    with pytest.raises(PPNNError, match="differ in length"):
        segment_ratios({"case": "c", "depth": [0.5, 0.6], "rmse_mm": {"learned": [1.0], "mlp": [1.0]}})
    assert normalised_depth({"kind": "water", "depth": [1.0, 2.0, 3.0]}).tolist() == [0.25, 0.5, 0.75]
