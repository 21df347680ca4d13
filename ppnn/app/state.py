"""Session-state defaults and the global sigma-cut choice (no Streamlit import).

Key prefixes: ``g_`` global (sidebar, shared by every page), then one prefix
per page: ``home_``, ``data_``, ``models_``, ``rmse_``, ``dev_``, ``err_``,
``drmse_``, ``d2_``, ``slab_``, ``time_``, ``hist_``, ``train_``, ``imaging_``, ``scan_``, ``scanner_``, ``dose_``. Widget keys
of the global sidebar are ``_w_`` + the persistent key: Streamlit drops the
state of a widget that a page run does not draw, so the persistent value lives
under a plain key and is copied into the widget key on every page.
"""

from __future__ import annotations

import copy
from collections.abc import MutableMapping
from typing import Any

from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import CUT_SIGMAS, CUT_VARIABLE_SETS, CutDefinition

__all__ = [
    "PAGE_TABLE",
    "CUT_CHOICES",
    "METHODS",
    "METHOD_LABELS",
    "PAGE_PREFIXES",
    "SESSION_DEFAULTS",
    "cut_k_from_choice",
    "cut_label",
    "CUT_SIGMA_LABELS",
    "CUT_VARS_LABELS",
    "cut_definition_from_state",
    "init_session_state",
    "widget_key",
]

#: the app's pages: (file in pages/, title, icon, navigation section); the first is the default.
#: No icons: a ':material/...:' page icon makes the browser fetch the favicon from
#: fonts.gstatic.com (the app must not leave loopback), and emoji need an emoji font.
PAGE_TABLE: tuple[tuple[str, str, str | None, str], ...] = (
    ("0_Home.py", "Home", None, "Start"),
    ("1_Data.py", "Data", None, "Start"),
    ("2_Models.py", "Models", None, "Start"),
    ("3_RMSE_vs_depth.py", "RMSE vs depth", None, "Figures"),
    ("4_Deviation_distributions.py", "Deviation distributions", None, "Figures"),
    ("5_Error_vs_deviation.py", "Error vs deviation", None, "Figures"),
    ("6_Track_explorer.py", "Track explorer", None, "Figures"),
    ("7_Second_derivative.py", "Second derivative", None, "Figures"),
    ("8_Slab_phantom.py", "Slab phantom", None, "Figures"),
    ("9_Execution_time.py", "Execution time", None, "Figures"),
    ("12_Imaging.py", "Imaging", None, "Figures"),
    ("13_Scanner.py", "Scanner", None, "Figures"),
    ("15_Dose.py", "Dose", None, "Figures"),
    ("10_Training_history.py", "Training history", None, "PPNN"),
    ("11_Train.py", "Train", None, "PPNN"),
    ("14_Cluster_run.py", "Cluster run", None, "Scale out"),
)

#: sidebar cut options: no cut, 1/2/3 sigma, or a free k
CUT_CHOICES: tuple[str, ...] = ("none", "1", "2", "3", "free")
#: sidebar cut definition options (ppnn.eval.cuts.CutDefinition): how sigma is got, which variables
CUT_SIGMA_LABELS: dict[str, str] = {"core": "core fit", "rms": "rms"}
CUT_VARS_LABELS: dict[str, str] = {"all": "E, dθ, dφ", "study": "E + own angle"}

#: estimator names of the contract (``make_estimator``), in display order
METHODS: tuple[str, ...] = ("mlp", "ppnn", "ppnn-plus", "slp", "csp")
METHOD_LABELS: dict[str, str] = {"mlp": "MLP", "ppnn": "PPNN", "ppnn-plus": "PPNN+", "slp": "SLP", "csp": "CSP"}

PAGE_PREFIXES: tuple[str, ...] = (
    "g_", "home_", "data_", "models_", "rmse_", "dev_", "err_", "drmse_", "d2_",
    "slab_", "time_", "hist_", "train_", "imaging_", "scan_", "scanner_", "dose_",
)

SESSION_DEFAULTS: dict[str, Any] = {
    # global sidebar
    "g_dataset": None,          # data set key (see discovery.DatasetEntry.key); None: first default
    "g_model": None,            # model folder name; None: the best model for the data set
    "g_model_user": False,      # True once the user picked a model (then it no longer follows the data set)
    "g_methods": ["mlp", "ppnn"],
    "g_cut_choice": "none",
    "g_cut_k": 2.5,             # used when g_cut_choice == "free"
    "g_cut_sigma": "core",      # sigma of the cut: core Gaussian fit or rms of the whole distribution
    "g_cut_vars": "all",        # cut variables: all (E, dtheta, dphi) or study (E and the projection's angle)
    "g_figures": {},            # figure registry (registry.FigureRegistry.as_state)
    # pages
    "data_sim_phantom": "water",
    "data_sim_energy_MeV": 200.0,
    "data_sim_physics": "full",
    "data_sim_protons": 20_000,
    "data_sim_seed": 1,
    "data_sim_thickness_mm": 200.0,
    "data_n_tracks_shown": 5,
    "rmse_show_bands": True,
    "rmse_compare_cuts": False,
    "rmse_show_sigma": True,     # PPNN+'s predicted sigma next to its RMSE
    "rmse_efficiency": False,    # efficiency curves (RMSE vs fraction kept; a second pass over the set)
    "err_bin_dtheta_mrad": 0.0,  # 0: automatic (sigma / 4)
    "err_range_sigmas": 10.0,
    "err_bin_dx_mm": 1.0,
    "drmse_mode": "deciles",
    "drmse_seed": 0,
    "drmse_index": 0,
    "d2_all_tracks": False,
    "train_source": "fresh",
    "train_protons": 100_000,
    "train_recipe": "fast",
    "train_epochs": 5,
    "train_seed": 0,
    "train_name": "",
    "imaging_mode": "radiograph",
    "imaging_phantom": "resolution_d100",
    "imaging_methods": ["slp", "mlp", "ppnn"],
    "imaging_depth_mm": 100.0,
    "imaging_angles": 36,
    "imaging_seed": 1,
    "imaging_hull": "none",
    # imaging_protons: AppSettings.imaging_protons (PPNN_APP_IMAGING_PROTONS), set by the page
    # (and imaging_vol_protons, the CT volume's, from it)
    "imaging_vol_angles": 36,
    "imaging_vol_slices": 8,
    "imaging_vol_beam": "parallel",
    "imaging_vol_binning": "axis",
    "scan_protons": 100_000,
    "scan_physics": "full",
    "scan_method": "mlp-numba",
    "scan_seed": 1,
    "scan_protons_per_task": 25_000,
    "scan_fused": True,
    "scan_cluster": "local",
    "scan_scheduler": "",
    "scan_out": "",
    # scan_workers: scan_view.default_workers() (one per core), set by the page
    "dose_source": "shipped",
    "dose_phantom": "ctp404",
    "dose_run_methods": ["mlp", "ppnn", "true"],
    "dose_run_policies": ["sigma-3", "none"],
    "dose_protons": 1_000_000,
    "dose_seeds": 1,
    "dose_pixel_mm": 0.5,
    "dose_angles": 90,
}


def widget_key(key: str) -> str:
    """The widget key that mirrors persistent session key ``key``."""
    return "_w_" + key


def init_session_state(state: MutableMapping[str, Any], defaults: dict[str, Any] | None = None) -> None:
    """Set every missing key of ``defaults`` (deep-copied, so lists are not shared)."""
    for key, value in (SESSION_DEFAULTS if defaults is None else defaults).items():
        if key not in state:
            state[key] = copy.deepcopy(value)


def cut_k_from_choice(choice: str, free_k: float) -> float | None:
    """Number of sigmas of the cut: None (keep all), 1, 2, 3 or ``free_k``.

    Raises
    ------
    PPNNError
        Unknown choice, or a free k that is not positive.
    """
    if choice not in CUT_CHOICES:
        raise PPNNError(f"sigma cut: expected one of {CUT_CHOICES}, found {choice!r}")
    if choice == "none":
        return None
    if choice == "free":
        k = float(free_k)
        if not k > 0:
            raise PPNNError(f"sigma cut k: expected > 0, found {free_k!r}")
        return k
    return float(choice)


def cut_definition_from_state(sigma: str, variables: str) -> CutDefinition:
    """The cut definition of the sidebar (``g_cut_sigma``, ``g_cut_vars``); unknown values refused."""
    if sigma not in CUT_SIGMAS or variables not in CUT_VARIABLE_SETS:
        raise PPNNError(f"cut definition: expected sigma in {CUT_SIGMAS} and variables in {CUT_VARIABLE_SETS}, "
                        f"found {sigma!r}, {variables!r}")
    return CutDefinition(sigma, variables)


def cut_label(k: float | None) -> str:
    """Human label of a cut: ``'no cut'`` or ``'2σ cut'`` / ``'2.5σ cut'``."""
    if k is None:
        return "no cut"
    return f"{k:g}σ cut"
