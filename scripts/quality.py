"""Path-estimation quality on the default evaluation data sets (numbers for README).

Run from the repository root: ``.venv/bin/python scripts/quality.py [--json OUT]``.
For each (data set, model) pair it prints, without cut and with 1/2/3 sigma cuts
(exit energy, dtheta and dphi within k sigma of a core Gaussian fit): the fraction
kept, RMSE per depth of MLP and PPNN (x and y pooled), the largest ratio
PPNN/MLP over 10-190 mm, the MLP peak RMSE and its depth.  Uses only library
functions (ppnn.reco.registry, ppnn.eval.cuts, ppnn.eval.metrics).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from ppnn.eval.cuts import SigmaCut
from ppnn.sim.datasets import ensure_dataset
from ppnn.reco.registry import make_estimator, reconstruct
from ppnn.eval.metrics import rmse_per_depth
from ppnn.io.trackset import read_trackset

CASES = [
    ("water200_em", "data/models/ppnn-water200-full"),
    ("water200_em", "data/models/ppnn-water200-em"),
    ("water200_full", "data/models/ppnn-water200-full"),
    ("water230_full", "data/models/ppnn-water230-full"),
    ("slab230_full", "data/models/ppnn-water230-full"),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    results = []
    cache: dict[str, tuple] = {}
    for name, model in CASES:
        if name not in cache:
            ts = read_trackset(ensure_dataset(name))
            mlp = make_estimator("mlp", ts.z_mm, energy_MeV=ts.meta.energy_MeV)
            cut = SigmaCut.fit_tracks(ts)
            cache[name] = (ts, reconstruct(ts, mlp), cut, mlp.metadata())
        ts, (mx, my), cut, mlp_meta = cache[name]
        ppnn = make_estimator("ppnn", ts.z_mm, energy_MeV=ts.meta.energy_MeV, model_dir=model)
        px, py = reconstruct(ts, ppnn)
        z = ts.z_mm
        depth = (z >= 10) & (z <= 190)
        for k in (None, 3, 2, 1):
            m = cut.mask_tracks(k, ts)
            r_mlp = rmse_per_depth(mx[m], my[m], ts.x_mm[m], ts.y_mm[m])
            r_nn = rmse_per_depth(px[m], py[m], ts.x_mm[m], ts.y_mm[m])
            ratio = r_nn[depth] / r_mlp[depth]
            row = {
                "dataset": name, "model": model.split("/")[-1], "cut_sigma": k,
                "n_tracks": int(ts.n_tracks), "fraction_kept": float(m.mean()),
                "mlp_mean_rmse_mm": float(r_mlp[1:-1].mean()), "ppnn_mean_rmse_mm": float(r_nn[1:-1].mean()),
                "mlp_peak_rmse_mm": float(r_mlp.max()), "mlp_peak_depth_mm": float(z[np.argmax(r_mlp)]),
                "ppnn_peak_rmse_mm": float(r_nn.max()),
                "ratio_max_10_190": float(ratio.max()), "ratio_min_10_190": float(ratio.min()),
                "reduction_percent_mean": float(100 * (1 - ratio).mean()),
                "reduction_percent_at_150mm": float(100 * (1 - r_nn[np.argmin(abs(z - 150))] / r_mlp[np.argmin(abs(z - 150))])),
                "mlp_coefficients_source": mlp_meta.get("coefficients", {}).get("source") if isinstance(mlp_meta.get("coefficients"), dict) else None,
            }
            results.append(row)
            print(f"{name:14s} {row['model']:20s} cut={str(k):4s} kept={row['fraction_kept']:.3f} "
                  f"MLP mean={row['mlp_mean_rmse_mm']:.4f} PPNN mean={row['ppnn_mean_rmse_mm']:.4f} "
                  f"ratio[10-190]={row['ratio_min_10_190']:.3f}..{row['ratio_max_10_190']:.3f} "
                  f"MLP peak={row['mlp_peak_rmse_mm']:.3f}@{row['mlp_peak_depth_mm']:.0f}mm "
                  f"red@150={row['reduction_percent_at_150mm']:.1f}%", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
