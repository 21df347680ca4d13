"""Path-estimation quality on the default evaluation data sets (the rows of ``docs/quality.json``).

Run from the repository root: ``.venv/bin/python scripts/quality.py [--json OUT] [--protons N]``.
For each (data set, model) pair it prints, without cut and with 3/2/1 sigma cuts
(exit energy, dtheta and dphi within k sigma of a core Gaussian fit): the fraction
kept, RMSE per depth of MLP and PPNN (x and y pooled), the range of the ratio
PPNN/MLP over 10-190 mm, the MLP peak RMSE and its depth.  The numbers come from
the one evaluation, :func:`ppnn.eval.evaluation.evaluate_trackset` (estimators from
:func:`ppnn.reco.registry.estimator_for_tracks`), as in the app and the report.
With ``--json docs/quality.json`` the docs generator (``scripts/readme_tables.py``)
writes the README and docs/results.md tables from that file.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.eval.evaluation import evaluate_trackset
from ppnn.io.atomic import write_json_atomic
from ppnn.io.trackset import read_trackset
from ppnn.reco.registry import estimator_for_tracks
from ppnn.sim.datasets import ensure_dataset

#: data set -> PPNN models evaluated on it (the study's pairs, plus the EM-trained model)
CASES: dict[str, tuple[str, ...]] = {
    "water200_em": ("ppnn/models/ppnn-water200-full", "ppnn/models/ppnn-water200-em"),
    "water200_full": ("ppnn/models/ppnn-water200-full",),
    "water230_full": ("ppnn/models/ppnn-water230-full",),
    "slab230_full": ("ppnn/models/ppnn-water230-full",),
}
CUTS: tuple[int | None, ...] = (None, 3, 2, 1)

__all__ = ["CASES", "CUTS", "quality_rows", "format_row", "main"]


def quality_rows(name: str, ts: Any, models: tuple[str, ...], *, n_boot: int = 0, seed: int = 0) -> list[dict]:
    """The rows of data set ``name`` (track set ``ts``) for each PPNN model directory."""
    mlp, note = estimator_for_tracks("mlp", ts)
    ests = {"mlp": mlp, **{Path(m).name: estimator_for_tracks("ppnn", ts, model=m)[0] for m in models}}
    ev = evaluate_trackset(ts, ests, dataset=name, seed=seed, n_boot=n_boot)
    z = ev.z_mm
    depth = (z >= 10) & (z <= 190)
    j150 = int(np.argmin(np.abs(z - 150)))
    rows = []
    for model in models:
        for k in CUTS:
            r_mlp = ev.rmse_curve("mlp", k)[0]
            r_nn = ev.rmse_curve(Path(model).name, k)[0]
            ratio = r_nn[depth] / r_mlp[depth]
            rows.append({
                "dataset": name, "model": Path(model).name, "cut_sigma": k,
                "n_tracks": ev.n_tracks, "fraction_kept": ev.fraction_kept(k),
                "mlp_mean_rmse_mm": float(r_mlp[1:-1].mean()), "ppnn_mean_rmse_mm": float(r_nn[1:-1].mean()),
                "mlp_peak_rmse_mm": float(r_mlp.max()), "mlp_peak_depth_mm": float(z[np.argmax(r_mlp)]),
                "ppnn_peak_rmse_mm": float(r_nn.max()),
                "ratio_max_10_190": float(ratio.max()), "ratio_min_10_190": float(ratio.min()),
                "reduction_percent_mean": float(100 * (1 - ratio).mean()),
                "reduction_percent_at_150mm": float(100 * (1 - r_nn[j150] / r_mlp[j150])),
                "mlp_coefficients_source": mlp.coefficients.source, "mlp_calibration": note,
            })
    return rows


def format_row(row: dict) -> str:
    """One printed line (the numbers of one row of ``docs/quality.json``)."""
    return (f"{row['dataset']:14s} {row['model']:20s} cut={str(row['cut_sigma']):4s} "
            f"kept={row['fraction_kept']:.3f} MLP mean={row['mlp_mean_rmse_mm']:.4f} "
            f"PPNN mean={row['ppnn_mean_rmse_mm']:.4f} "
            f"ratio[10-190]={row['ratio_min_10_190']:.3f}..{row['ratio_max_10_190']:.3f} "
            f"MLP peak={row['mlp_peak_rmse_mm']:.3f}@{row['mlp_peak_depth_mm']:.0f}mm "
            f"red@150={row['reduction_percent_at_150mm']:.1f}%")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the rows as JSON (docs/quality.json)")
    ap.add_argument("--data-dir", default="data/tracks", help="track-set cache (default data/tracks)")
    ap.add_argument("--protons", type=int, default=None,
                    help="primaries per data set (same set-up and seed; default: the full sets)")
    ap.add_argument("--n-boot", type=int, default=0, help="bootstrap replicates (default 0: no CIs)")
    args = ap.parse_args()
    results = []
    for name, models in CASES.items():
        ts = read_trackset(ensure_dataset(name, data_dir=args.data_dir, n_protons=args.protons))
        for row in quality_rows(name, ts, models, n_boot=args.n_boot):
            results.append(row)
            print(format_row(row), flush=True)
    if args.json:
        write_json_atomic(args.json, results, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
