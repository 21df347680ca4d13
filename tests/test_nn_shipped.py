"""The shipped-model rule (ppnn.nn.shipped) against the models in ppnn/models, and its CLI use."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from ppnn.cli.main import main
from ppnn.core.errors import ModelError
from ppnn.io.trackset import write_trackset
from ppnn.nn.shipped import (
    SHIPPED_MODELS_DIR,
    describe_shipped_model,
    list_shipped_models,
    physics_class,
    select_shipped_model,
)
from ppnn.sim.datasets import DEFAULT_DATASETS
from ppnn.sim.phantom import get_phantom
from ppnn.sim.synthetic import make_synthetic_trackset
from ppnn.sim.transport import plane_depths_mm

ROOT = Path(__file__).resolve().parents[1]
WATER = get_phantom("water").to_json_dict()
SLAB = get_phantom("slab").to_json_dict()
Z = np.arange(201, dtype=np.float64)  # 0..200 mm every 1 mm, the shipped models' grid


def _pick(**kw) -> str:
    args = dict(energy_MeV=200.0, z_mm=Z, phantom=WATER, physics="full") | kw
    return select_shipped_model(**args).name


def test_shipped_dir_is_the_package_data_models() -> None:
    assert SHIPPED_MODELS_DIR == ROOT / "ppnn" / "models"  # package data: found through importlib.resources


def test_list_reads_every_shipped_model_and_only_those() -> None:
    models = {m["name"]: m for m in list_shipped_models()}
    assert set(models) == {"ppnn-water200-em", "ppnn-water200-em-study", "ppnn-water200-full",
                           "ppnn-water200-full-study", "ppnn-water230-full", "ppnn-water230-full-study",
                           "ppnn-plus-water200-em", "ppnn-plus-water200-full",  # PPNN+
                           "ppnn-plus-water230-full",
                           # trained on the silicon-strip scanner's measurement
                           "ppnn-water200-full-silicon-strip", "ppnn-plus-water200-full-silicon-strip"}
    for name, m in models.items():
        meta = json.loads((SHIPPED_MODELS_DIR / name / "meta.json").read_text())
        assert m["energy_MeV"] == meta["energy_MeV"] and m["physics"] == meta["physics"]
        assert m["n_planes"] == len(meta["z_mm"]) == 201
        if name.startswith("ppnn-plus"):
            assert m["arch"] == "ppnn-plus" and not m["linear_baseline"]
            continue
        assert m["linear_baseline"] == (not name.endswith("-study"))
        assert m["arch"] == ("ppnn-study" if name.endswith("-study") else "ppnn")
        assert m["path"] == SHIPPED_MODELS_DIR / name
        assert m["scanner"] == ("silicon-strip" if name.endswith("-silicon-strip") else None)


@pytest.mark.parametrize("energy, physics, phantom, expected", [
    (200.0, "em", WATER, "ppnn-water200-em"),  # EM set -> EM model
    (200.0, "full", WATER, "ppnn-water200-full"),  # full set -> full model
    (200.0, "gate:QGSP_BIC", WATER, "ppnn-water200-full"),  # an import is full physics
    (200.0, "synthetic", WATER, "ppnn-water200-full"),
    (230.0, "full", WATER, "ppnn-water230-full"),  # 230 MeV -> 230 model
    (230.0 * (1 + 5e-4), "full", WATER, "ppnn-water230-full"),  # within 0.1 %
    (230.0, "full", SLAB, "ppnn-water230-full"),  # the study's water network on the slab phantom
])
def test_select_matches_energy_physics_phantom(energy, physics, phantom, expected) -> None:
    assert _pick(energy_MeV=energy, physics=physics, phantom=phantom) == expected


def test_select_study_form_only_when_asked() -> None:
    assert _pick(physics="em", arch="ppnn-study") == "ppnn-water200-em-study"
    assert _pick(energy_MeV=230.0, arch="ppnn-study") == "ppnn-water230-full-study"
    with pytest.raises(ModelError, match="arch must be one of"):
        _pick(arch="mlp")


@pytest.mark.parametrize("kw, words", [
    (dict(energy_MeV=150.0), ["150 MeV", "no model at 150 MeV", "200 MeV, 230 MeV"]),
    (dict(energy_MeV=200.5), ["no model at 200.5 MeV"]),  # 0.25 % off: not the same beam
    (dict(z_mm=np.arange(0.0, 201.0, 2.0)), ["101 planes", "plane grid", "201 planes 0-200 mm"]),
    (dict(z_mm=Z * 0.9), ["plane grid"]),  # same count, other depths (180 mm phantom)
    (dict(energy_MeV=230.0, physics="em"), ["em physics", "full physics only"]),
    (dict(phantom={"name": "bone", "slabs": [{"material": "BONE_CORTICAL_ICRU49", "thickness_mm": 200.0}]}),
     None),  # no bone model: the water model is used (study's rule), so no error
])
def test_select_refuses_naming_what_did_not_match(kw, words) -> None:
    if words is None:
        assert _pick(**kw) == "ppnn-water200-full"
        return
    with pytest.raises(ModelError) as info:
        _pick(**kw)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_select_for_each_default_data_set() -> None:
    """The app's and report's default sets get the model of their own physics and energy."""
    expected = {"water200_em": "ppnn-water200-em", "water200_full": "ppnn-water200-full",
                "water230_full": "ppnn-water230-full", "slab230_full": "ppnn-water230-full"}
    for name, cfg in DEFAULT_DATASETS.items():
        z = plane_depths_mm(cfg.phantom.thickness_mm, cfg.plane_spacing_mm)
        got = select_shipped_model(energy_MeV=cfg.energy_MeV, z_mm=z, phantom=cfg.phantom.to_json_dict(),
                                   physics=cfg.physics)
        assert got.name == expected[name], name


def _fake_models(tmp_path: Path, names: dict[str, dict]) -> Path:
    """A models folder of copies of shipped meta.json files (edited) with placeholder weights."""
    root = tmp_path / "models"
    root.mkdir()
    for name, (src, edit) in names.items():
        d = root / name
        d.mkdir()
        meta = json.loads((SHIPPED_MODELS_DIR / src / "meta.json").read_text())
        meta.update(edit)
        (d / "meta.json").write_text(json.dumps(meta))
        (d / "model.safetensors").write_bytes(b"placeholder")
    return root


def test_exact_phantom_beats_water_and_study_form_is_the_fallback(tmp_path) -> None:
    root = _fake_models(tmp_path, {
        "a-water230": ("ppnn-water230-full", {}),
        "b-slab230-study": ("ppnn-water230-full-study", {"phantom": SLAB}),
    })
    (root / "TRAINING_LOG.md").write_text("not a model\n")
    (root / "broken").mkdir()
    (root / "broken" / "meta.json").write_text("{not json")
    (root / "broken" / "model.safetensors").write_bytes(b"x")
    (root / "no-weights").mkdir()
    shutil.copy(SHIPPED_MODELS_DIR / "ppnn-water230-full" / "meta.json", root / "no-weights" / "meta.json")
    assert [m["name"] for m in list_shipped_models(root)] == ["a-water230", "b-slab230-study"]
    # the slab model fits the slab set exactly: it wins over the water model although it is study-form
    assert select_shipped_model(energy_MeV=230.0, z_mm=Z, phantom=SLAB, physics="full",
                                models_dir=root).name == "b-slab230-study"
    assert select_shipped_model(energy_MeV=230.0, z_mm=Z, phantom=WATER, physics="full",
                                models_dir=root).name == "a-water230"
    # only a study-form model fits: arch "ppnn" takes it rather than refusing
    (tmp_path / "x").mkdir()
    only_study = _fake_models(tmp_path / "x", {"s": ("ppnn-water200-em-study", {})})
    assert select_shipped_model(energy_MeV=200.0, z_mm=Z, phantom=WATER, physics="em",
                                models_dir=only_study).name == "s"


def test_empty_models_dir_is_a_model_error(tmp_path) -> None:
    with pytest.raises(ModelError, match="holds no model directories"):
        select_shipped_model(energy_MeV=200.0, z_mm=Z, phantom=WATER, physics="em", models_dir=tmp_path)


def test_physics_class_and_description() -> None:
    assert [physics_class(p) for p in ("em", " EM ", "full", "gate:QGSP_BIC", "gate:em")] == \
        ["em", "em", "full", "full", "full"]
    d = describe_shipped_model(SHIPPED_MODELS_DIR / "ppnn-water230-full", phantom=SLAB)
    assert d.startswith("ppnn-water230-full (230 MeV, full physics, phantom water") and "phantom slab" in d
    assert "applied" not in describe_shipped_model(SHIPPED_MODELS_DIR / "ppnn-water200-em", phantom=WATER)


# ----------------------------------------------------------------------------- the CLI default
@pytest.fixture(scope="module")
def sets(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("shipped_sets")
    base = make_synthetic_trackset(300, n_planes=201, seed=11)  # water, 200 mm, 200 MeV, 1 mm planes
    out = {}
    for name, physics, energy in (("em", "em", 200.0), ("full", "full", 200.0), ("e150", "full", 150.0)):
        ts = dataclasses.replace(base, meta=dataclasses.replace(base.meta, physics=physics, energy_MeV=energy))
        out[name] = write_trackset(d / f"{name}.h5", ts)
    return out


def test_reconstruct_without_model_uses_the_matching_shipped_model(sets, tmp_path, capsys) -> None:
    out = tmp_path / "p.h5"
    assert main(["reconstruct", "--tracks", str(sets["em"]), "--method", "ppnn", "--out", str(out),
                 "--no-progress"]) == 0
    err = capsys.readouterr().err
    using = [ln for ln in err.splitlines() if "using shipped model" in ln]
    assert len(using) == 1 and using[0].startswith("ppnn reconstruct: using shipped model ppnn-water200-em ("), err
    with h5py.File(out, "r") as h5:
        meta = json.loads(h5.attrs["metadata_json"])
        assert h5["x_pred_mm"].shape == (300, 201)
    assert Path(meta["model_dir"]).name == "ppnn-water200-em"
    assert meta["estimator"]["model_id"].startswith("ppnn-water200-em-")


def test_evaluate_without_model_uses_the_full_physics_model(sets, tmp_path, capsys) -> None:
    out = tmp_path / "e.json"
    assert main(["evaluate", "--tracks", str(sets["full"]), "--methods", "ppnn", "--json", str(out),
                 "--n-boot", "2", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "ppnn evaluate: using shipped model ppnn-water200-full (" in err
    res = json.loads(out.read_text())
    assert res["methods"]["ppnn"]["estimator"]["model_id"].startswith("ppnn-water200-full-")


def test_reconstruct_of_a_150_MeV_set_without_model_is_one_line_exit_2(sets, tmp_path, capsys) -> None:
    out = tmp_path / "p.h5"
    assert main(["reconstruct", "--tracks", str(sets["e150"]), "--method", "ppnn", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no model at 150 MeV" in err and not out.exists()


@pytest.mark.parametrize("physics, expected", [("em", "ppnn-plus-water200-em"), ("full", "ppnn-plus-water200-full")])
def test_select_ppnn_plus_picks_the_shipped_ppnn_plus(physics, expected) -> None:
    assert _pick(energy_MeV=200.0, physics=physics, phantom=WATER, arch="ppnn-plus") == expected
