"""The app's model folders: the user's (writable, ``PPNN_APP_MODEL_DIR``) first, then the shipped ones."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from ppnn.app import discovery
from ppnn.app.settings import PROJECT_DIR, AppSettings
from ppnn.core.errors import ModelError
from ppnn.nn.shipped import SHIPPED_MODELS_DIR
from ppnn.sim.phantom import get_phantom
from ppnn.sim.transport import plane_depths_mm

WATER200_FULL = {"energy_MeV": 200.0, "z_mm": plane_depths_mm(200.0, 1.0), "phantom": get_phantom("water").to_json_dict(),
                 "physics": "full"}


def _copy_model(name: str, dest: Path) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("meta.json", "model.safetensors"):
        shutil.copy(SHIPPED_MODELS_DIR / name / f, dest / f)
    return dest


def test_model_dirs_are_the_user_folder_then_the_shipped_one(tmp_path) -> None:
    s = AppSettings.from_env({"PPNN_APP_MODEL_DIR": str(tmp_path / "mine")})
    assert s.model_dir == tmp_path / "mine"
    assert s.model_dirs == (tmp_path / "mine", SHIPPED_MODELS_DIR)
    off = AppSettings.from_env({"PPNN_APP_MODEL_DIR": str(tmp_path / "mine"), "PPNN_APP_SHIPPED_MODELS": "0"})
    assert off.model_dirs == (tmp_path / "mine",)
    assert AppSettings.from_env({"PPNN_APP_MODEL_DIR": str(SHIPPED_MODELS_DIR)}).model_dirs == (SHIPPED_MODELS_DIR,)
    assert AppSettings.from_env({}).model_dir == PROJECT_DIR / "data" / "models"  # relative: in the project folder


def test_listing_takes_a_name_from_the_first_folder(tmp_path) -> None:
    mine = tmp_path / "mine"
    _copy_model("ppnn-water230-full", mine / "ppnn-water200-full")  # shadows the shipped model of that name
    _copy_model("ppnn-water200-em", mine / "my-em")
    models = discovery.list_models((mine, SHIPPED_MODELS_DIR))
    names = [m.name for m in models]
    assert names == sorted(names) and len(names) == 12 and "my-em" in names
    by_name = {m.name: m for m in models}
    assert by_name["ppnn-water200-full"].path == mine / "ppnn-water200-full"
    assert by_name["ppnn-water200-full"].energy_MeV == 230.0
    assert by_name["ppnn-water230-full"].path == SHIPPED_MODELS_DIR / "ppnn-water230-full"


def test_a_fitting_user_model_comes_before_the_shipped_one(tmp_path) -> None:
    mine = tmp_path / "mine"
    dirs = (mine, SHIPPED_MODELS_DIR)
    assert discovery.preferred_model(discovery.list_models(dirs), WATER200_FULL, dirs).name == "ppnn-water200-full"
    _copy_model("ppnn-water200-full", mine / "my-water200")
    entry = discovery.preferred_model(discovery.list_models(dirs), WATER200_FULL, dirs)
    assert entry.name == "my-water200" and entry.path == mine / "my-water200"
    plus = discovery.preferred_model(discovery.list_models(dirs), WATER200_FULL, dirs, arch="ppnn-plus")
    assert plus.path == SHIPPED_MODELS_DIR / "ppnn-plus-water200-full"
    with pytest.raises(ModelError, match="no model at 150 MeV"):
        discovery.preferred_model(discovery.list_models(dirs), {**WATER200_FULL, "energy_MeV": 150.0}, dirs)
