"""Launch the app: warm the server process up, then ``streamlit run app.py`` in it.

``python -m ppnn.app.launch [streamlit options]`` is what ``scripts/run_app.sh``
runs.  Before the server listens it does, once per process, the work that every
first page view would otherwise wait for (measured in the app server on this
2-core machine, ``bench/bench_app.py``):

* the imports of the pages' modules (streamlit's elements, pandas, plotly, numba);
* numba's start-up (its extension entry points, the registries, scipy's BLAS
  check: about 2 s of CPU on the first call of any compiled function) and the
  loading of the evaluation's kernels from numba's on-disk cache, by evaluating a
  small synthetic set (:func:`warm_up`: 2 000 straight tracks, MLP and the shipped
  PPNN; nothing is written).

The server then answers its health check a few seconds later, and the first
evaluation a user asks for starts with the kernels loaded.  ``--no-warm-up``
skips it (``streamlit run app.py`` as is).  Only the process is warmed: no data
set is read and nothing is evaluated ahead of the user.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

__all__ = ["warm_up", "main"]

APP = Path(__file__).resolve().parents[2] / "app.py"


def warm_up(n_tracks: int = 2000, n_planes: int = 201) -> float:
    """Import the app's modules and run a small evaluation; returns the seconds it took.

    The synthetic set: ``n_tracks`` straight 200 MeV tracks through 200 mm of water
    on ``n_planes`` planes (deterministic, seed 0), evaluated with the MLP and, when the
    app's model folder has one, the shipped 200 MeV PPNN
    (:func:`ppnn.eval.evaluation.evaluate_trackset`, 4 bootstrap replicates): the same
    compiled kernels as a real evaluation.
    """
    t0 = time.perf_counter()
    from ppnn.app import cached, panels, shell  # noqa: F401  (the pages' imports, kept in sys.modules)
    from ppnn.eval.evaluation import evaluate_trackset
    from ppnn.reco.registry import make_estimator

    rng = np.random.default_rng(0)
    z = np.linspace(0.0, 200.0, n_planes)
    x0, y0, tx, ty, kx, ky = rng.normal(0.0, 1.0, (6, n_tracks)) * np.array([[1.0], [1.0], [0.01], [0.01],
                                                                             [0.003], [0.003]])
    f32 = np.float32
    tracks = SimpleNamespace(  # the fields of a track set read from a file: float32 (N, P) and (N,)
        z_mm=z, x_mm=(x0[:, None] + tx[:, None] * z).astype(f32), y_mm=(y0[:, None] + ty[:, None] * z).astype(f32),
        theta_in_rad=tx.astype(f32), theta_out_rad=(tx + kx).astype(f32), phi_in_rad=ty.astype(f32),
        phi_out_rad=(ty + ky).astype(f32), energy_in_MeV=np.full(n_tracks, 200.0, f32),
        energy_out_MeV=rng.normal(60.0, 2.0, n_tracks).astype(f32))
    ests = {"mlp": make_estimator("mlp", z, energy_MeV=200.0)}  # float64 paths
    model = _default_ppnn(z)
    if model is not None:  # float32 paths, and the PPNN's kernel and tables (mapped from numba's and our cache)
        ests["ppnn"] = make_estimator("ppnn", z, energy_MeV=200.0, model=model)
    evaluate_trackset(tracks, ests, n_boot=4, seed=0, chunk=n_tracks)
    return time.perf_counter() - t0


def _default_ppnn(z_mm: np.ndarray):
    """The shipped PPNN of the app's first figure (200 MeV, water, full physics; the app's model folder,
    ``PPNN_APP_MODEL_DIR``), loaded; None when there is none."""
    from ppnn.app.settings import AppSettings
    from ppnn.core.errors import PPNNError
    from ppnn.nn.modelio import load_model
    from ppnn.nn.shipped import select_shipped_model
    from ppnn.sim.phantom import get_phantom

    try:
        path = select_shipped_model(energy_MeV=200.0, z_mm=z_mm, phantom=get_phantom("water").to_json_dict(),
                                    physics="full", models_dir=AppSettings.from_env().model_dir)
        return load_model(path)
    except (PPNNError, OSError):
        return None


def main(argv: list[str] | None = None) -> int:
    """``[--no-warm-up] [streamlit run options]``: warm up (unless told not to), then serve ``app.py``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if "--no-warm-up" in args:
        args.remove("--no-warm-up")
    else:
        try:
            print(f"PPNN Studio: server process warmed up in {warm_up():.1f} s", flush=True)
        except Exception as exc:  # noqa: BLE001  (an optimisation only: the app serves without it)
            print(f"PPNN Studio: warm-up skipped ({type(exc).__name__}: {exc})", flush=True)
    from streamlit.web import cli as stcli

    sys.argv = ["streamlit", "run", str(APP), *args]
    return int(stcli.main() or 0)


if __name__ == "__main__":
    sys.exit(main())
