"""The cut definition in the app's sidebar: it changes the figures, and the cached evaluation keys on it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ppnn.app import state
from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import CutDefinition

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def app_env(tmp_path_factory):
    from appenv import prepare_app_env

    env = prepare_app_env(tmp_path_factory.mktemp("ppnn_app_cuts"), protons=3000, n_boot=4,
                          datasets=("water200_full",))
    mp = pytest.MonkeyPatch()
    for k, v in env.items():
        mp.setenv(k, v)
    yield env
    mp.undo()


def _legend(at) -> str:
    charts = at.get("plotly_chart")
    assert charts, "no figure"
    return " ".join(t.get("name", "") for t in json.loads(charts[0].proto.spec)["data"])


def test_sidebar_cut_definition_reevaluates_and_relabels(app_env):
    from streamlit.testing.v1 import AppTest

    at = AppTest.from_file(str(ROOT / "app.py"), default_timeout=300)
    at.run()
    at.radio(key="_w_g_cut_choice").set_value("1").run()
    assert not at.exception, [e.value for e in at.exception]
    core_all = _legend(at)
    at.radio(key="_w_g_cut_sigma").set_value("rms").run()
    assert not at.exception, [e.value for e in at.exception]
    rms_all = _legend(at)
    at.radio(key="_w_g_cut_vars").set_value("study").run()
    assert not at.exception, [e.value for e in at.exception]
    rms_study = _legend(at)
    # the fraction kept in the legend follows the definition: three different evaluations
    assert len({core_all, rms_all, rms_study}) == 3, (core_all, rms_all, rms_study)
    assert at.session_state["g_cut_sigma"] == "rms" and at.session_state["g_cut_vars"] == "study"
    assert "rms, study variables" in " ".join(str(e.value) for e in at.subheader)
    # back to the default: the first evaluation again, from the cache
    at.radio(key="_w_g_cut_sigma").set_value("core").run()
    at.radio(key="_w_g_cut_vars").set_value("all").run()
    assert _legend(at) == core_all


def test_cut_definition_from_state():
    assert state.cut_definition_from_state("rms", "study") == CutDefinition("rms", "study")
    assert state.SESSION_DEFAULTS["g_cut_sigma"] == "core" and state.SESSION_DEFAULTS["g_cut_vars"] == "all"
    with pytest.raises(PPNNError, match="cut definition"):
        state.cut_definition_from_state("mad", "all")
