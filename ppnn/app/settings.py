"""App settings read from environment variables (documented in ``docs/app.md``).

Relative folders are resolved against the project folder :data:`PROJECT_DIR`: the
folder of the app (``app.py``, ``pages/``, ``data/``), ``PPNN_APP_PROJECT_DIR`` when set,
else the working directory (the launcher, :mod:`ppnn.app.launch`, sets it to the folder
of the ``app.py`` it serves).  The package's own files (the shipped models,
:data:`ppnn.nn.shipped.SHIPPED_MODELS_DIR`) are package data and never written.

=========================  ==========================================================
``PPNN_APP_PROJECT_DIR``   the project folder (default: the working directory).
``PPNN_APP_PROTONS``       primaries per default data set the app generates; unset:
                           the sizes of :data:`ppnn.sim.datasets.DEFAULT_DATASETS`. Tests
                           set it small (e.g. 5000) so a run takes seconds.
``PPNN_APP_DATA_DIR``      track-set folder (default ``data/tracks``).
``PPNN_APP_MODEL_DIR``     the user's model folder (default ``data/models``): trained and
                           uploaded models are written here; listed with the shipped ones.
``PPNN_APP_SHIPPED_MODELS`` ``1`` (default): list the package's shipped models too; ``0``:
                           only the model folder (tests copy the models they use).
``PPNN_APP_MAX_UPLOAD_MB`` upload size limit in MB (default 200, as
                           ``server.maxUploadSize`` in ``.streamlit/config.toml``).
``PPNN_APP_MAX_POINTS``    most points drawn per scatter-like trace (default 20000).
``PPNN_APP_DATASETS``      comma list of default data sets shown (default: all).
``PPNN_APP_BENCH_DIR``     benchmark results folder (default ``bench``; ``*.json``).
``PPNN_APP_N_BOOT``        bootstrap replicates of the RMSE bands (default 32; 0: none).
``PPNN_APP_IMAGING_PROTONS`` default primaries of the Imaging page (default 200000;
                           tests set it small).
``PPNN_APP_DOSE_RESULTS``  the equal-dose results file the Dose page shows (default: the
                           benchmark's ``bench/results/dose.json`` of a source checkout).
=========================  ==========================================================
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from ppnn.core.errors import PPNNError
from ppnn.nn.shipped import SHIPPED_MODELS_DIR

__all__ = ["AppSettings", "PROJECT_DIR", "display_path"]

#: the project folder (``app.py``, ``pages/``, ``data/``): ``PPNN_APP_PROJECT_DIR``, else the
#: working directory at import; relative ``PPNN_APP_*`` folders are resolved against it
PROJECT_DIR: Path = Path(os.environ.get("PPNN_APP_PROJECT_DIR", "").strip() or os.getcwd()).resolve()


def display_path(path: Path | str) -> str:
    """``path`` as the pages show it: relative to the project (``data/tracks``) when inside it,
    else as configured (an absolute ``PPNN_APP_*`` folder elsewhere)."""
    p = Path(path)
    try:
        return p.resolve().relative_to(PROJECT_DIR).as_posix() or "."
    except ValueError:
        return str(p)


def _int_env(env: Mapping[str, str], name: str, default: int | None, minimum: int) -> int | None:
    raw = env.get(name, "").strip()
    if not raw:
        return default
    try:
        value = int(float(raw))
    except ValueError:
        raise PPNNError(f"environment variable {name}: expected an integer, found {raw!r}") from None
    if value < minimum:
        raise PPNNError(f"environment variable {name}: expected >= {minimum}, found {value}")
    return value


def _dir_env(env: Mapping[str, str], name: str, default: str) -> Path:
    path = Path(env.get(name, "").strip() or default)
    return path if path.is_absolute() else PROJECT_DIR / path


@dataclass(frozen=True)
class AppSettings:
    """Knobs of the app; build with :meth:`from_env`.

    Attributes
    ----------
    data_dir : Path
        Where track sets (``*.h5``) live.
    model_dir : Path
        The user's model folder: trained and uploaded models are written here.
    protons : int or None
        Primaries per default data set, or None for the library defaults.
    max_upload_bytes : int
        Upload size limit in bytes.
    max_plot_points : int
        Most points per scatter-like trace sent to the browser.
    dataset_names : tuple of str or None
        Default data sets to offer (None: all of ``DEFAULT_DATASETS``).
    n_boot : int
        Bootstrap replicates for the RMSE bands (0: no bands).
    bench_dir : Path
        Folder searched (recursively) for benchmark result ``*.json`` files.
    imaging_protons : int
        Default primaries of a radiograph or CT on the Imaging page.
    shipped_model_dir : Path or None
        The package's shipped models (read-only), listed after ``model_dir``; None: not listed.
    dose_results : Path or None
        The equal-dose results file of the Dose page; None: the benchmark's
        (:data:`ppnn.analysis.dose_study.SHIPPED_DOSE_RESULTS`).
    """

    data_dir: Path
    model_dir: Path
    protons: int | None = None
    max_upload_bytes: int = 200 * 1024 * 1024
    max_plot_points: int = 20_000
    dataset_names: tuple[str, ...] | None = field(default=None)
    n_boot: int = 32
    bench_dir: Path = PROJECT_DIR / "bench"
    imaging_protons: int = 200_000
    shipped_model_dir: Path | None = SHIPPED_MODELS_DIR
    dose_results: Path | None = None

    @property
    def model_dirs(self) -> tuple[Path, ...]:
        """The folders the app lists models from, in order: ``model_dir``, then the shipped models
        (once: when ``model_dir`` is the shipped folder itself it is listed once)."""
        dirs = [self.model_dir]
        if self.shipped_model_dir is not None and Path(self.shipped_model_dir).resolve() != Path(self.model_dir).resolve():
            dirs.append(Path(self.shipped_model_dir))
        return tuple(dirs)

    def __post_init__(self) -> None:
        if self.protons is not None and self.protons < 100:
            raise PPNNError(f"AppSettings.protons: expected >= 100, found {self.protons}")
        if self.max_upload_bytes <= 0:
            raise PPNNError(f"AppSettings.max_upload_bytes: expected > 0, found {self.max_upload_bytes}")
        if self.n_boot < 0:
            raise PPNNError(f"AppSettings.n_boot: expected >= 0, found {self.n_boot}")
        if self.max_plot_points < 100:
            raise PPNNError(f"AppSettings.max_plot_points: expected >= 100, found {self.max_plot_points}")
        if self.imaging_protons < 100:
            raise PPNNError(f"AppSettings.imaging_protons: expected >= 100, found {self.imaging_protons}")

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> "AppSettings":
        """Read the ``PPNN_APP_*`` variables (``os.environ`` by default)."""
        env = os.environ if env is None else env
        names = tuple(n.strip() for n in env.get("PPNN_APP_DATASETS", "").split(",") if n.strip())
        max_mb = _int_env(env, "PPNN_APP_MAX_UPLOAD_MB", 200, 1)
        return cls(
            data_dir=_dir_env(env, "PPNN_APP_DATA_DIR", "data/tracks"),
            model_dir=_dir_env(env, "PPNN_APP_MODEL_DIR", "data/models"),
            protons=_int_env(env, "PPNN_APP_PROTONS", None, 100),
            max_upload_bytes=int(max_mb) * 1024 * 1024,
            max_plot_points=int(_int_env(env, "PPNN_APP_MAX_POINTS", 20_000, 100)),
            dataset_names=names or None,
            n_boot=int(_int_env(env, "PPNN_APP_N_BOOT", 32, 0)),
            bench_dir=_dir_env(env, "PPNN_APP_BENCH_DIR", "bench"),
            imaging_protons=int(_int_env(env, "PPNN_APP_IMAGING_PROTONS", 200_000, 100)),
            shipped_model_dir=SHIPPED_MODELS_DIR if _int_env(env, "PPNN_APP_SHIPPED_MODELS", 1, 0) else None,
            dose_results=_dir_env(env, "PPNN_APP_DOSE_RESULTS", "") if env.get("PPNN_APP_DOSE_RESULTS", "").strip()
            else None,
        )
