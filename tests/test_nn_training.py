"""PPNN training: recipes, split, loss bookkeeping, early stopping, determinism, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from ppnn.core.errors import PPNNError
from ppnn.reco.ppnn_estimator import PPNNEstimator
from ppnn.nn.modelio import HISTORY_FILE, load_model, read_meta
from ppnn.sim.synthetic import make_synthetic_trackset
from ppnn.nn.training import (
    TrainConfig,
    split_tracks,
    train,
    train_to_dir,
    training_data_from_trackset,
)

# tiny runs: one thread (the test machine is shared), small batches
TINY = dict(epochs=4, batch_size=128, num_threads=1, patience=None)


@pytest.fixture(scope="module")
def ts():
    return make_synthetic_trackset(1500, n_planes=51, thickness_mm=200.0, seed=21, nuclear_fraction=0.1)


@pytest.fixture(scope="module")
def data(ts):
    return training_data_from_trackset(ts, file="synthetic")


def test_recipes_follow_the_study_and_validate():
    paper = TrainConfig.from_recipe("paper")
    # the study: Adam, lr fixed at 1e-5, batch 32, 1000 epochs, 80/20 split
    assert (paper.batch_size, paper.lr, paper.epochs, paper.schedule, paper.val_fraction) == (32, 1e-5, 1000, "constant", 0.2)
    assert paper.patience is None
    fast = TrainConfig.from_recipe("fast", epochs=3)
    assert (fast.epochs, fast.lr, fast.batch_size) == (3, 3e-3, 2048)
    assert TrainConfig.from_recipe("paper", patience=5).patience == 5
    with pytest.raises(PPNNError, match="TrainConfig.recipe"):
        TrainConfig.from_recipe("slow")
    with pytest.raises(PPNNError, match="TrainConfig.batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(PPNNError, match="TrainConfig.val_fraction"):
        TrainConfig(val_fraction=1.0)
    with pytest.raises(PPNNError, match="TrainConfig.schedule"):
        TrainConfig(schedule="step")


def test_split_is_by_track_and_seeded():
    tr, va, n_tr, n_va = split_tracks(100, 2, 0.2, seed=4)
    assert (n_tr, n_va) == (80, 20)
    assert len(tr) == 160 and len(va) == 40
    assert set(tr).isdisjoint(va) and set(tr) | set(va) == set(range(200))
    # x sample t and y sample t + 100 of a track are on the same side
    assert set(va % 100) == set(va[va < 100]) and len(set(va % 100)) == 20
    tr2, va2, _, _ = split_tracks(100, 2, 0.2, seed=4)
    np.testing.assert_array_equal(va, va2)
    assert not np.array_equal(va, split_tracks(100, 2, 0.2, seed=5)[1])


def test_training_lowers_validation_loss(data):
    result = train(data, TrainConfig.from_recipe("fast", **TINY), progress=False)
    first = result.history[0]["val_loss"]
    # predicting the training mean gives about 1 in normalised units
    assert result.best_val_loss < 0.8 * first
    assert result.best_val_loss < 0.8
    assert result.epochs_run == 4 and result.stopped == "epochs"
    assert result.n_train_tracks == 1200 and result.n_val_tracks == 300
    assert result.n_train_samples == 2400 and result.n_val_samples == 600


def test_val_loss_in_mm2_equals_estimator_error_on_validation_tracks(data):
    cfg = TrainConfig.from_recipe("fast", **TINY, seed=2)
    result = train(data, cfg, progress=False)
    _, va, _, _ = split_tracks(data.n_tracks, 2, cfg.val_fraction, cfg.seed)
    from ppnn.nn.modelio import LoadedModel

    est = PPNNEstimator(LoadedModel.from_net(result.net, meta={"model_id": "t"}, z_mm=data.z_mm, path=None))
    pred = est.predict(data.pos_in_mm[va], data.ang_in_rad[va], data.pos_out_mm[va], data.ang_out_rad[va],
                       out=np.empty((len(va), len(data.z_mm))))
    true_interior = data.offsets_mm[va] + data.pos_in_mm[va, None]
    mse_mm2 = np.mean((pred[:, 1:-1] - true_interior) ** 2)
    assert mse_mm2 == pytest.approx(result.best_val_mse_mm2, rel=1e-4)
    # the normalised loss weights each plane by 1 / var(offset) of the training split
    net = result.net
    norm = np.mean(((pred[:, 1:-1] - true_interior) / net.out_std.numpy()) ** 2)
    assert norm == pytest.approx(result.best_val_loss, rel=1e-4)


def test_same_seed_same_model_other_seed_other_model(data):
    cfg = TrainConfig.from_recipe("fast", **TINY | {"epochs": 2}, seed=9)
    a = train(data, cfg, progress=False)
    b = train(data, cfg, progress=False)
    c = train(data, TrainConfig.from_recipe("fast", **TINY | {"epochs": 2}, seed=10), progress=False)
    for k, v in a.net.state_dict().items():
        assert torch.equal(v, b.net.state_dict()[k]), k
    assert [h["val_loss"] for h in a.history] == [h["val_loss"] for h in b.history]
    assert not torch.equal(a.net.layers[0].weight, c.net.layers[0].weight)


def test_early_stopping_restores_best_weights(data):
    # min_delta 0.9: no later epoch counts as a 90 % improvement -> stop after patience
    cfg = TrainConfig.from_recipe("fast", **TINY | {"epochs": 10, "patience": 2}, min_delta=0.9)
    result = train(data, cfg, progress=False)
    assert result.stopped == "early_stopping"
    assert result.epochs_run == 3 and result.best_epoch == 1
    assert result.best_val_loss == result.history[0]["val_loss"]
    assert result.history[2]["val_loss"] < result.history[0]["val_loss"]  # later epochs were better...
    # ...but the weights of epoch 1 (the recorded best) are the ones kept
    _, va, _, _ = split_tracks(data.n_tracks, 2, cfg.val_fraction, cfg.seed)
    f = torch.from_numpy(np.stack([data.pos_out_mm[va] - data.pos_in_mm[va],
                                   data.ang_out_rad[va] - data.ang_in_rad[va]], 1))
    err = (result.net.predict(f).numpy() - data.offsets_mm[va]) / result.net.out_std.numpy()
    assert np.mean(err**2) == pytest.approx(result.history[0]["val_loss"], rel=1e-4)


def test_callback_sees_each_epoch_and_can_stop(data):
    seen = []

    def on_epoch(epoch, train_loss, val_loss):
        seen.append((epoch, train_loss, val_loss))
        return epoch < 2

    result = train(data, TrainConfig.from_recipe("fast", **TINY), on_epoch=on_epoch, progress=False)
    assert result.stopped == "callback" and result.epochs_run == 2
    assert seen == [(h["epoch"], h["train_loss"], h["val_loss"]) for h in result.history]


def test_time_limit_stops_before_an_overrunning_epoch(data):
    result = train(data, TrainConfig.from_recipe("fast", **TINY, time_limit_s=1e-6), progress=False)
    assert result.stopped == "time_limit" and result.epochs_run == 1


def test_max_tracks_uses_the_first_tracks(data):
    result = train(data, TrainConfig.from_recipe("fast", **TINY | {"epochs": 1}, max_tracks=500), progress=False)
    assert result.n_train_tracks + result.n_val_tracks == 500


def test_cli_trains_and_writes_a_loadable_model(tmp_path, ts, capsys):
    from ppnn.cli.main import main
    from ppnn.io.trackset import write_trackset

    tracks = write_trackset(tmp_path / "train.h5", ts)
    out = tmp_path / "models" / "ppnn-synthetic"
    argv = ["train", "--tracks", str(tracks), "--out", str(out), "--epochs", "2", "--batch-size", "256",
            "--seed", "3", "--threads", "1", "--quiet"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["epochs_run"] == 2
    meta = read_meta(out)
    assert meta["training_data"]["file"] == str(tracks)
    assert meta["training_data"]["seed"] == 21 and meta["training_data"]["n_tracks"] == 1500
    assert meta["training"]["recipe"] == "fast" and meta["training"]["config"]["seed"] == 3
    assert meta["validation"]["rmse_mm"] == pytest.approx(math.sqrt(meta["validation"]["mse_mm2"]))
    history = json.loads((out / HISTORY_FILE).read_text())
    assert [h["epoch"] for h in history] == [1, 2]
    assert {"train_loss", "val_loss", "train_mse_mm2", "val_mse_mm2"} <= set(history[0])
    loaded = load_model(out, expect_energy_MeV=200.0, expect_z_mm=ts.z_mm)
    assert loaded.net.config.n_outputs == 49
    # a second run into the same directory needs --overwrite
    assert main(argv) == 2
    assert "already exists" in capsys.readouterr().err
    assert main([*argv, "--overwrite", "--epochs", "1"]) == 0


def test_train_to_dir_refuses_existing_model(tmp_path, data):
    out, _ = train_to_dir(data, tmp_path / "m", TrainConfig.from_recipe("fast", **TINY | {"epochs": 1}), progress=False)
    with pytest.raises(PPNNError, match="already exists"):
        train_to_dir(data, out, TrainConfig.from_recipe("fast", **TINY | {"epochs": 1}), progress=False)


def test_compare_recipes_script_writes_both_curves(tmp_path):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "compare_recipes.py"
    spec = importlib.util.spec_from_file_location("compare_recipes", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "recipes.json"
    assert mod.main(["--synthetic", "300", "--budget-s", "1.5", "--threads", "1", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    fast, paper = report["runs"]["fast"], report["runs"]["paper"]
    assert fast["config"]["batch_size"] == 2048 and paper["config"]["batch_size"] == 32
    assert len(fast["history"]) == fast["epochs_run"] >= 1
    assert paper["stopped"] == "time_limit" and paper["epochs_run"] < 1000
    comp = report["comparison"]
    assert comp["fast_over_paper"] == pytest.approx(fast["best_val_loss"] / paper["best_val_loss"])
    assert 0 < report["affine_lstsq_baseline"]["val_loss"] < 1.5
