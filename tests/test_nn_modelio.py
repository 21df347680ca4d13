"""PPNN model files: round trip, provenance, and refusal of bad or unsafe files."""

from __future__ import annotations

import hashlib
import json
import pickle
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from ppnn.analysis.history import history_from_model_dir
from ppnn.core.errors import ModelError
from ppnn.nn.modelio import HISTORY_FILE, META_FILE, WEIGHTS_FILE, load_model, read_history, read_meta, save_model
from ppnn.nn.network import PPNN, PPNNConfig

Z_MM = np.linspace(0.0, 200.0, 201)


def _net(seed: int = 0) -> PPNN:
    g = torch.Generator().manual_seed(seed)
    net = PPNN(PPNNConfig(), generator=g)
    net.set_normalisation(torch.tensor([0.1, 0.001]), torch.tensor([4.0, 0.04]),
                          torch.randn(199, generator=g), torch.rand(199, generator=g) + 0.1)
    return net.eval()


def _save(path, net=None, **kw):
    args = dict(z_mm=Z_MM, energy_MeV=200.0, phantom={"name": "water", "slabs": []}, physics="full",
                training_data={"file": "train.h5", "seed": 7, "n_tracks": 1000},
                validation={"loss_normalised": 0.4})
    args.update(kw)
    return save_model(path, net if net is not None else _net(), **args)


@pytest.fixture
def model(tmp_path):
    return _save(tmp_path / "ppnn-water200-full")


def _edit_meta(model_dir, fn):
    meta = json.loads((model_dir / META_FILE).read_text())
    fn(meta)
    (model_dir / META_FILE).write_text(json.dumps(meta))


class _Payload:
    """A pickle that would create a file when unpickled (it must never run)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (exec, (f"with open({self.path!r}, 'w') as f: f.write('pwned')",))


def test_round_trip_gives_identical_predictions(model):
    net = _net()
    loaded = load_model(model, expect_energy_MeV=200.0, expect_z_mm=Z_MM, expect_thickness_mm=200.0)
    f = torch.randn(64, 2, generator=torch.Generator().manual_seed(1)) * torch.tensor([3.0, 0.03])
    assert torch.equal(loaded.net.predict(f), net.predict(f))
    for k, v in net.state_dict().items():
        assert torch.equal(loaded.net.state_dict()[k], v), k
    np.testing.assert_array_equal(loaded.z_mm, Z_MM)


def test_meta_records_provenance_and_the_weights_hash(model):
    meta = read_meta(model)
    assert meta["energy_MeV"] == 200.0 and meta["physics"] == "full"
    assert meta["n_planes"] == 201 and meta["plane_spacing_mm"] == 1.0 and meta["thickness_mm"] == 200.0
    assert meta["architecture"]["hidden"] == [24, 48, 96] and meta["architecture"]["n_outputs"] == 199
    assert meta["training_data"]["seed"] == 7
    assert meta["weights_sha256"] == hashlib.sha256((model / WEIGHTS_FILE).read_bytes()).hexdigest()
    assert meta["model_id"] == f"ppnn-water200-full-{meta['weights_sha256'][:12]}"
    assert meta["normalisation"]["in_std"] == pytest.approx([4.0, 0.04])


def test_refuses_another_energy(model):
    with pytest.raises(ModelError, match=r"trained on 200 MeV.*tracks are 230 MeV"):
        load_model(model, expect_energy_MeV=230.0)


def test_refuses_another_plane_count_or_depths_or_thickness(model):
    with pytest.raises(ModelError, match=r"201 planes.*101 planes.*plane count differs"):
        load_model(model, expect_z_mm=np.linspace(0.0, 200.0, 101))
    with pytest.raises(ModelError, match="plane depths differ"):
        load_model(model, expect_z_mm=np.linspace(0.0, 100.0, 201))
    with pytest.raises(ModelError, match=r"200 mm thick phantom.*cross 180 mm"):
        load_model(model, expect_thickness_mm=180.0)


def test_refuses_missing_files(tmp_path, model):
    with pytest.raises(ModelError, match="does not exist"):
        load_model(tmp_path / "nope")
    (model / WEIGHTS_FILE).unlink()
    with pytest.raises(ModelError, match=f"{WEIGHTS_FILE} is missing"):
        load_model(model)
    (model / META_FILE).unlink()
    with pytest.raises(ModelError, match=f"{META_FILE} is missing"):
        load_model(model)


def test_refuses_truncated_and_altered_weights(model):
    data = (model / WEIGHTS_FILE).read_bytes()
    (model / WEIGHTS_FILE).write_bytes(data[:20])
    with pytest.raises(ModelError, match="corrupt"):
        load_model(model)
    altered = bytearray(data)
    altered[-5] ^= 0xFF  # flip bits in the last tensor's data
    (model / WEIGHTS_FILE).write_bytes(bytes(altered))
    with pytest.raises(ModelError, match="does not match meta.json"):
        load_model(model)


def test_refuses_missing_meta_field_and_bad_json(model):
    _edit_meta(model, lambda m: m.pop("energy_MeV"))
    with pytest.raises(ModelError, match=r"lacks required field.*energy_MeV"):
        load_model(model)
    (model / META_FILE).write_text("{not json")
    with pytest.raises(ModelError, match="not valid JSON"):
        load_model(model)


def _rewrite_weights(model, state):
    save_file(state, str(model / WEIGHTS_FILE))
    sha = hashlib.sha256((model / WEIGHTS_FILE).read_bytes()).hexdigest()
    _edit_meta(model, lambda m: m.update(weights_sha256=sha))


def test_refuses_nan_weights(model):
    state = {k: v.clone() for k, v in _net().state_dict().items()}
    state["layers.2.weight"][3, 4] = float("nan")
    _rewrite_weights(model, state)
    with pytest.raises(ModelError, match=r"layers.2.weight.*NaN"):
        load_model(model)


def test_refuses_tensor_shapes_that_do_not_match_meta(model):
    _edit_meta(model, lambda m: m["architecture"].update(hidden=[24, 48, 97]))
    with pytest.raises(ModelError, match=r"layers.2.weight.*shape \(96, 48\).*needs \(97, 48\)"):
        load_model(model)


def test_refuses_missing_tensor(model):
    state = dict(_net().state_dict())
    del state["out_std"]
    _rewrite_weights(model, state)
    with pytest.raises(ModelError, match=r"missing \['out_std'\]"):
        load_model(model)


def test_payload_is_live_positive_control(tmp_path):
    # the payload used below really executes code when unpickled
    sentinel = tmp_path / "control.txt"
    pickle.loads(pickle.dumps(_Payload(sentinel)))
    assert sentinel.read_text() == "pwned"


def test_refuses_a_pickle_renamed_to_safetensors_without_running_it(model, tmp_path):
    sentinel = tmp_path / "pwned.txt"
    (model / WEIGHTS_FILE).write_bytes(pickle.dumps({"w": _Payload(sentinel)}, protocol=4))
    with pytest.raises(ModelError, match="is a Python pickle, not safetensors; refusing"):
        load_model(model)
    assert not sentinel.exists()
    torch.save({"w": _Payload(sentinel)}, model / WEIGHTS_FILE)  # zip container with a pickle inside
    with pytest.raises(ModelError, match="torch.save format.*refusing"):
        load_model(model)
    assert not sentinel.exists()


def test_legacy_state_dict_pt_loads_only_with_weights_only(model, tmp_path):
    net = _net()
    (model / WEIGHTS_FILE).unlink()
    torch.save(net.state_dict(), model / "model.pt")
    loaded = load_model(model)
    f = torch.ones(3, 2)
    assert torch.equal(loaded.net.predict(f), net.predict(f))
    sentinel = tmp_path / "pwned.txt"
    torch.save({"layers.0.weight": _Payload(sentinel)}, model / "model.pt")
    with pytest.raises(ModelError, match=r"model.pt refused.*never loaded"):
        load_model(model)
    assert not sentinel.exists()
    (model / "model.pt").write_bytes(pickle.dumps(_Payload(sentinel)))
    with pytest.raises(ModelError, match="model.pt refused"):
        load_model(model)
    assert not sentinel.exists()


def test_save_is_atomic_and_refuses_to_clobber(tmp_path, model):
    with pytest.raises(ModelError, match="already exists"):
        _save(model)
    first = read_meta(model)["weights_sha256"]
    _save(model, _net(5), overwrite=True)
    assert read_meta(model)["weights_sha256"] != first
    assert sorted(p.name for p in tmp_path.iterdir()) == [model.name]  # no temp or backup dirs left
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(ModelError, match="without meta.json"):
        _save(other, overwrite=True)
    assert (other / "keep.txt").read_text() == "mine"


def test_save_refuses_mismatched_planes_and_nan(tmp_path):
    with pytest.raises(ModelError, match="202 planes"):
        _save(tmp_path / "m", z_mm=np.linspace(0, 200, 202))
    net = _net()
    with torch.no_grad():
        net.layers[0].bias[0] = float("inf")
    with pytest.raises(ModelError, match="NaN or inf"):
        _save(tmp_path / "m", net)
    assert not (tmp_path / "m").exists()


def test_copy_of_model_dir_loads_with_same_id(model, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(model, copy)
    assert load_model(copy).model_id == load_model(model).model_id


def test_the_one_history_reader(tmp_path):
    rows = [{"epoch": 1, "train_loss": 2.0, "val_loss": 2.5, "time_s": 1.0},
            {"epoch": 2, "train_loss": 1.0, "val_loss": 1.5, "time_s": 2.0}]
    d = _save(tmp_path / "m", history=rows)
    assert read_history(d) == rows
    df = history_from_model_dir(d)  # the report's and the app's table come from it
    assert df[df["split"] == "validation"]["loss"].tolist() == [2.5, 1.5]
    (d / HISTORY_FILE).write_text('{"history": []}')
    with pytest.raises(ModelError, match="list of per-epoch objects"):
        read_history(d)
    (d / HISTORY_FILE).write_text("[{")
    with pytest.raises(ModelError, match="not valid JSON"):
        read_history(d)
    with pytest.raises(ModelError, match="missing"):
        read_history(_save(tmp_path / "no-history"))
