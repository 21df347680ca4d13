"""The equal-dose benchmark: the dose each estimator x policy needs for a given RSP noise at matched resolution.

    .venv/bin/python bench/bench_dose.py                      # 4e6 protons per seed, seeds 101 102 103
    .venv/bin/python bench/bench_dose.py --summarize          # recompute the summary of the results file
    .venv/bin/python bench/bench_dose.py --phantom ctp404-air --hull known --protons 2000000 \
        --methods slp csp mlp true --policies sigma-3 none oracle --out bench/results/dose_ctp404-air.json

One simulated CT scan per seed (CTP404 in its water box, 200 MeV, full physics, ideal scanner,
0.5 mm pixels, 180 projections), reconstructed from nested random subsets of its protons (from
1e5 to the full count) along every method's paths with every policy
(:mod:`ppnn.imaging.dose_series`); the headline per method x policy
(:func:`ppnn.analysis.dose_study.dose_study_summary`): the dose needed for RSP noise at most 1 % at
MTF10 at least 5 lp/cm, with a Student-t CI over the seeds, and its ratio to the MLP with 3-sigma
cuts.  The results file (default ``bench/results/dose.json``, the one the Dose page, the report and
README read) is rewritten after every seed, so an interrupted run resumes (``--seeds`` already in
the file are skipped, or, when ``--policies`` names policies a seed lacks, those are run on the same
scan and added).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from ppnn.analysis.dose_study import DOSE_SCHEMA, dose_results, run_dose_series, write_dose_results

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "dose.json"
METHODS = ["mlp", "csp", "ppnn", "ppnn-plus", "true"]
POLICIES = ["sigma-3", "none", "inverse-variance", "oracle", "path-variance", "learned-filter"]


def _extend(a: argparse.Namespace, series: list[dict], seed: int) -> None:
    """A seed already in the file: run the policies it lacks (same scan: same seed, counts and methods with
    the true path's Monte Carlo planes) and add their points; the full-scan dose must be the same bytes."""
    old = next(s for s in series if s["seed"] == seed)
    missing = [p for p in a.policies if p not in old["policies"]]
    if not missing:
        print(f"seed {seed}: in {a.out}, skipped", flush=True)
        return
    s = run_dose_series(a.phantom, seed=seed, n_protons=a.protons, n_angles=a.angles, pixel_mm=a.pixel_mm,
                        methods=old["methods"], policies=missing, levels=a.levels, hull=a.hull,
                        progress=lambda k, n: print(f"seed {seed} (+{','.join(missing)}): {k}/{n}", end="\r",
                                                    flush=True))
    if s["dose_mean_mGy"] != old["dose_mean_mGy"] or s["counts"] != old["counts"]:
        sys.exit(f"bench_dose: seed {seed}'s new run is not the same scan as the file's (dose or counts differ)")
    old["points"] += s["points"]
    old["policies"] += missing
    old["wall_time_s"] = old["wall_time_s"] + s["wall_time_s"]
    print(f"seed {seed}: + {', '.join(missing)} in {s['wall_time_s']:.0f} s", flush=True)
    write_dose_results(a.out, dose_results(series, load_average=os.getloadavg()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--phantom", default="ctp404")
    ap.add_argument("--hull", default="none", help="none | known | carve (objects in air)")
    ap.add_argument("--protons", type=int, default=4_000_000)
    ap.add_argument("--angles", type=int, default=180)
    ap.add_argument("--pixel-mm", type=float, default=0.5)
    ap.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103])
    ap.add_argument("--methods", nargs="+", default=METHODS)
    ap.add_argument("--policies", nargs="+", default=POLICIES)
    ap.add_argument("--levels", type=int, default=6, help="subset counts, log-spaced from 1e5 to --protons")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--summarize", action="store_true", help="only recompute the summary of --out")
    a = ap.parse_args()
    old = json.loads(a.out.read_text()) if a.out.exists() else None
    series = list(old["series"]) if old and old.get("schema") == DOSE_SCHEMA else []
    if not a.summarize:
        done = {s["seed"] for s in series}
        for seed in a.seeds:
            if seed in done:
                _extend(a, series, seed)
                continue
            s = run_dose_series(a.phantom, seed=seed, n_protons=a.protons, n_angles=a.angles, pixel_mm=a.pixel_mm,
                                methods=a.methods, policies=a.policies, levels=a.levels, hull=a.hull,
                                progress=lambda k, n: print(f"seed {seed}: {k}/{n}", end="\r", flush=True))
            series.append(s)
            print(f"seed {seed}: {s['wall_time_s']:.0f} s, full-scan dose {s['dose_mean_mGy']:.4f} mGy", flush=True)
            write_dose_results(a.out, dose_results(series, load_average=os.getloadavg()))
    if not series:
        sys.exit(f"bench_dose: no series in {a.out}")
    for s in series:  # the series of runs made before the hull was recorded in them: this run's --hull
        s.setdefault("hull", a.hull)
    res = dose_results(series, load_average=os.getloadavg())
    write_dose_results(a.out, res)
    print(res["answer"])


if __name__ == "__main__":
    main()
