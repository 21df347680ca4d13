"""Streaming synthetic tracks through an estimator (ppnn.bench.streaming)."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.bench.streaming import stream_synthetic, write_synthetic_trackset
from ppnn.core.errors import PPNNError
from ppnn.io.trackset import read_trackset
from ppnn.reco.pipeline import reconstruct
from ppnn.reco.registry import make_estimator

Z = np.linspace(0.0, 200.0, 201)  # the study's planes, mm


def test_stream_synthetic_is_seeded_and_complete():
    est = make_estimator("mlp-numba", Z, energy_MeV=200.0)
    sums = []
    for _ in range(2):
        acc = {"rows": 0, "sum": 0.0}

        def sink(x, y, acc=acc):
            acc["rows"] += x.shape[0]
            acc["sum"] += float(x[:, 100].sum() + y[:, 100].sum())

        st = stream_synthetic(2300, est, chunk_size=1000, seed=9, sink=sink, progress=False)
        assert acc["rows"] == 2300 and st.n_tracks == 2300
        sums.append(acc["sum"])
    assert sums[0] == sums[1]
    with pytest.raises(PPNNError, match="chunk_size"):
        stream_synthetic(10, est, chunk_size=0, progress=False)


def test_synthetic_file_interior_is_the_mlp_of_its_measurements(tmp_path):
    src = write_synthetic_trackset(tmp_path / "s.h5", 1500, seed=2, chunk_size=600, progress=False)
    ts = read_trackset(src)
    px, py = reconstruct(ts, make_estimator("mlp", ts.z_mm, energy_MeV=200.0))
    assert np.abs(px - ts.x_mm).max() < 1e-4 and np.abs(py - ts.y_mm).max() < 1e-4
    assert ts.meta.extra["generator"] == "ppnn.bench.streaming.write_synthetic_trackset"
