"""Launch the app: warm the server process up, then ``streamlit run app.py`` in it.

``python -m ppnn.app.launch [--app PATH] [streamlit options]`` is what ``scripts/run_app.sh``
runs.  The app (``app.py`` and ``pages/``) is part of the project folder, not of the
installed package: the launcher serves ``--app PATH`` (default ``app.py`` of the working
directory, i.e. run it from the checkout's root) and makes that file's folder the
project folder of the settings (``PPNN_APP_PROJECT_DIR``, :mod:`ppnn.app.settings`).
Before the server listens it does, once per process, the work that every first page
view would otherwise wait for (timings in ``docs/app.md``, Speed):

* the imports of the pages' modules (streamlit's elements, pandas, plotly, numba);
* numba's start-up (its extension entry points, the registries, scipy's BLAS
  check, paid on the first call of any compiled function) and the loading of the evaluation's kernels from numba's on-disk cache, by evaluating a
  small synthetic set (:func:`warm_up`: 2 000 synthetic tracks, MLP and the shipped
  PPNN; nothing is written).

The server then answers its health check a few seconds later, and the first
evaluation a user asks for starts with the kernels loaded.  ``--no-warm-up``
skips it (``streamlit run app.py`` as is).  Only the process is warmed: no data
set is read and nothing is evaluated ahead of the user.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["APP_FILE", "app_path", "warm_up", "main"]

#: the app's entry point, relative to the working directory unless ``--app`` says otherwise
APP_FILE = "app.py"


def app_path(args: list[str]) -> Path:
    """The app to serve: ``--app PATH`` (removed from ``args``), else ``app.py`` of the working directory.

    Raises
    ------
    SystemExit
        The file does not exist (the message says to run from the checkout's root or pass ``--app``).
    """
    raw = APP_FILE
    if "--app" in args:
        i = args.index("--app")
        if i + 1 >= len(args):
            raise SystemExit("ppnn.app.launch: --app needs a path (the project's app.py)")
        raw = args[i + 1]
        del args[i:i + 2]
    path = Path(raw).resolve()
    if not path.is_file():
        raise SystemExit(f"ppnn.app.launch: no app at {path}: run from the project folder (the checkout's "
                         f"root, where app.py and pages/ are) or pass --app PATH")
    return path


def warm_up(n_tracks: int = 2000, n_planes: int = 201) -> float:
    """Import the app's modules and run a small evaluation; returns the seconds it took.

    The synthetic set: ``n_tracks`` 200 MeV tracks through 200 mm of water on
    ``n_planes`` planes (:func:`ppnn.sim.synthetic.make_synthetic_trackset`, seed 0),
    evaluated with the MLP and, when the app's model folder has one, the shipped 200 MeV PPNN
    (:func:`ppnn.eval.evaluation.evaluate_trackset`, 4 bootstrap replicates): the same
    compiled kernels as a real evaluation.
    """
    t0 = time.perf_counter()
    from ppnn.app import cached, panels, shell  # noqa: F401  (the pages' imports, kept in sys.modules)
    from ppnn.eval.evaluation import evaluate_trackset
    from ppnn.reco.registry import make_estimator

    from ppnn.sim.synthetic import make_synthetic_trackset

    tracks = make_synthetic_trackset(n_tracks, n_planes, 200.0, seed=0, energy_MeV=200.0)
    z = tracks.z_mm
    ests = {"mlp": make_estimator("mlp", z, energy_MeV=200.0)}  # float64 paths
    model = _default_ppnn(z)
    if model is not None:  # float32 paths, and the PPNN's kernel and tables (mapped from numba's and our cache)
        ests["ppnn"] = make_estimator("ppnn", z, energy_MeV=200.0, model=model)
    evaluate_trackset(tracks, ests, n_boot=4, seed=0, chunk=n_tracks)
    return time.perf_counter() - t0


def _default_ppnn(z_mm: np.ndarray):
    """The PPNN of the app's first figure (200 MeV, water, full physics) from the first of the app's
    model folders (``AppSettings.model_dirs``: the user's, then the shipped) that has one, loaded;
    None when none has."""
    from ppnn.app.settings import AppSettings
    from ppnn.core.errors import PPNNError
    from ppnn.nn.modelio import load_model
    from ppnn.nn.shipped import select_shipped_model
    from ppnn.sim.phantom import get_phantom

    for folder in AppSettings.from_env().model_dirs:
        try:
            return load_model(select_shipped_model(energy_MeV=200.0, z_mm=z_mm, phantom=get_phantom("water").to_json_dict(),
                                                   physics="full", models_dir=folder))
        except (PPNNError, OSError):
            continue
    return None


def main(argv: list[str] | None = None) -> int:
    """``[--app PATH] [--no-warm-up] [streamlit run options]``: warm up (unless told not to), then serve the app."""
    args = list(sys.argv[1:] if argv is None else argv)
    app = app_path(args)
    os.environ.setdefault("PPNN_APP_PROJECT_DIR", str(app.parent))  # before ppnn.app.settings is imported
    if "--no-warm-up" in args:
        args.remove("--no-warm-up")
    else:
        try:
            print(f"PPNN Studio: server process warmed up in {warm_up():.1f} s", flush=True)
        except Exception as exc:  # noqa: BLE001  (an optimisation only: the app serves without it)
            print(f"PPNN Studio: warm-up skipped ({type(exc).__name__}: {exc})", flush=True)
    from streamlit.web import cli as stcli

    sys.argv = ["streamlit", "run", str(app), *args]
    return int(stcli.main() or 0)


if __name__ == "__main__":
    sys.exit(main())
