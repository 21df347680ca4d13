"""Code-listing sections of the docs generator (``scripts/readme_tables.py``): commands, estimators, shipped models.

These sections are written from the code, not from result files: ``commands`` lists
:data:`ppnn.cli.main.COMMANDS` with each command module's ``HELP`` line;
``estimators`` lists :data:`ppnn.reco.registry.ESTIMATORS` (name, what it is, what it
needs, which method it reproduces faster) and ``models`` lists the models under
``<root>/ppnn/models`` as :func:`ppnn.nn.shipped.list_shipped_models` reads their
``meta.json`` (no weights are loaded, torch is not imported).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from readme_format import md_table

__all__ = ["CODE_SECTIONS", "section_commands", "section_estimators", "section_models"]


def _needs(info: object) -> str:
    """What an :class:`~ppnn.reco.registry.EstimatorInfo` needs and takes, as a short phrase."""
    parts = [label for flag, label in (("needs_energy", "beam energy (MeV)"), ("needs_model", "a model"),
                                       ("uses_mlp_coefficients", "MLP coefficients"),
                                       ("accepts_track_energies", "per-track energies"),
                                       ("both_projections", "x and y at once"))
             if getattr(info, flag, False)]
    return ", ".join(parts) or "the plane depths only"


def section_commands(root: Path) -> str:
    """Every command of ``ppnn`` (console script and ``python -m ppnn``) with its one-line help."""
    import importlib

    from ppnn.cli.main import COMMANDS

    rows = [[f"`{name}`", importlib.import_module(module).HELP] for name, module in COMMANDS.items()]
    return md_table(["command", "what it does"], rows, "ll")


def section_estimators(root: Path) -> str:
    """Every method of the one estimator registry, in registry order."""
    from ppnn.reco.registry import ESTIMATORS, STUDY_METHODS

    rows = [[f"`{name}`", info.description, _needs(info),
             f"`{info.fast_variant_of}`" if info.fast_variant_of else "-"] for name, info in ESTIMATORS.items()]
    study = ", ".join(f"`{m}`" for m in STUDY_METHODS)
    return (f"`ppnn.reco.registry.ESTIMATORS`: {len(ESTIMATORS)} methods (`--method` of `reconstruct`, `radiograph`, "
            f"`ct`, `scan`; `--methods` of `evaluate`, `report`, `bench`); `STUDY_METHODS` (the study's four methods "
            f"and the reference MLP): {study}.\n\n"
            + md_table(["method", "what", "needs", "same paths as, faster"], rows, "llll"))


def section_models(root: Path) -> str:
    """Every usable model under ``root / ppnn/models`` with what the shipped-model rule matches on."""
    from ppnn.nn.shipped import list_shipped_models

    models = list_shipped_models(root / "ppnn" / "models")
    rows = []
    for m in models:
        phantom = (m["phantom"] or {}).get("name", "-")
        rmse = "-" if m["validation_rmse_mm"] is None else f"{m['validation_rmse_mm']:.3f}"
        rows.append([f"`{m['name']}`", m["arch"], f"{m['energy_MeV']:g}", m["physics"], phantom,
                     f"{m['n_planes']} ({m['z_first_mm']:g}-{m['z_last_mm']:g} mm)", m["scanner"] or "ideal",
                     ", ".join(m["features"]), rmse])
    return (f"`ppnn/models/`: {len(models)} models (`ppnn.nn.shipped.list_shipped_models`; "
            f"`ppnn.nn.shipped.select_shipped_model` picks one for a track set).\n\n"
            + md_table(["model", "arch", "energy (MeV)", "physics", "phantom", "planes", "trained on", "inputs",
                        "validation RMSE (mm)"], rows, "lllllllll"))


#: generated section name -> renderer (the repository root -> Markdown body)
CODE_SECTIONS: dict[str, Callable[[Path], str]] = {
    "commands": section_commands,
    "estimators": section_estimators,
    "models": section_models,
}
