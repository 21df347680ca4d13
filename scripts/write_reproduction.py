"""The reproduction table: the study's quantitative claims beside ours, under four cut definitions.

Run from the repository root::

    .venv/bin/python scripts/write_reproduction.py                 # evaluate, write docs/reproduction.json, update the docs
    .venv/bin/python scripts/write_reproduction.py --readme-only   # only update the docs from docs/reproduction.json

It evaluates the default data sets (``ppnn.sim.datasets``: simulated when missing)
with the MLP and the shipped PPNN models (the study's pairing) under the four cut
definitions (``core``/``rms`` sigma x ``all``/``study`` variables) by the one
evaluation (:func:`ppnn.eval.reproduction.reproduce`), reads the speed figures from
a benchmark result (``bench/results/latest.json``, not re-measured) and writes the rows,
intervals and provenance to ``docs/reproduction.json``.  The Markdown is written by the
one docs generator, ``scripts/readme_tables.py`` (section ``reproduction`` of
``docs/results.md``, section ``headline`` of README.md), which this script runs
afterwards unless ``--no-readme``.  Nothing is typed by hand.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

from ppnn import __version__
from ppnn.analysis.reproduction_table import reproduction_markdown
from ppnn.core.errors import PPNNError
from ppnn.eval.reproduction import default_inputs, reproduce
from ppnn.io.atomic import write_json_atomic
from ppnn.reco.pipeline import progress_callback

__all__ = ["write_docs", "main"]


def write_docs() -> int:
    """Run the one docs generator (``scripts/readme_tables.py``) on its default files; its exit status."""
    spec = importlib.util.spec_from_file_location("readme_tables", Path(__file__).resolve().parent / "readme_tables.py")
    readme_tables = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(readme_tables)
    return readme_tables.main([])


def main() -> int:
    """Command line; returns 0 on success, 2 on a bad input (one line on stderr)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-dir", default="data/tracks", help="track-set cache (default data/tracks)")
    ap.add_argument("--model-dir", default=None, help="folder of the PPNN models (default: the shipped models, ppnn/models)")
    ap.add_argument("--protons", type=int, default=None,
                    help="primaries per data set (same set-up and seed; default: the full sets)")
    ap.add_argument("--n-boot", type=int, default=64, help="bootstrap replicates (default 64)")
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    ap.add_argument("--bench", default="bench/results/latest.json", help="benchmark result for the speed claims")
    ap.add_argument("--json", default="docs/reproduction.json", help="output JSON (default docs/reproduction.json)")
    ap.add_argument("--no-readme", action="store_true", help="do not run the docs generator afterwards")
    ap.add_argument("--readme-only", action="store_true",
                    help="evaluate nothing: only run the docs generator (it reads docs/reproduction.json)")
    args = ap.parse_args()
    try:
        if not args.readme_only:
            t0 = time.perf_counter()
            bench = json.loads(Path(args.bench).read_text())
            cb, close = progress_callback("simulate (missing data sets)")
            try:
                paths, ests, prov = default_inputs(args.data_dir, n_protons=args.protons,
                                                   models_dir=args.model_dir, progress=cb)
            finally:
                close()
            bars: dict = {}

            def progress(name: str, done: int, total: int) -> None:
                if name not in bars:
                    for _, c in bars.values():
                        c()
                    bars[name] = progress_callback(f"evaluate {name} (4 cut definitions)")
                bars[name][0](done, total)

            rep = reproduce(paths, ests, bench, n_boot=args.n_boot, seed=args.seed, progress=progress)
            for _, c in bars.values():
                c()
            result = rep.to_json_dict()
            result["meta"].update({"inputs": prov, "bench": args.bench, "software_version": __version__,
                                   "command": "python scripts/write_reproduction.py " + " ".join(sys.argv[1:]),
                                   "seconds": round(time.perf_counter() - t0, 1),
                                   "tracks": {k: str(Path(v)) for k, v in paths.items()}})
            write_json_atomic(args.json, result, indent=1, allow_nan=False)
            print(reproduction_markdown(rep.table, rep.sentence))
            print(f"written {args.json} ({result['meta']['seconds']} s)")
        if not args.no_readme:
            return write_docs()
    except (PPNNError, OSError, json.JSONDecodeError, KeyError) as exc:
        print(f"reproduction: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
