"""App settings read from environment variables (documented in ``docs/app.md``).

=========================  ==========================================================
``PPNN_APP_PROTONS``       primaries per default data set the app generates; unset:
                           the sizes of :data:`ppnn.sim.datasets.DEFAULT_DATASETS`. Tests
                           set it small (e.g. 5000) so a run takes seconds.
``PPNN_APP_DATA_DIR``      track-set folder (default ``data/tracks``).
``PPNN_APP_MODEL_DIR``     model folder (default ``data/models``).
``PPNN_APP_MAX_UPLOAD_MB`` upload size limit in MB (default 200, as
                           ``server.maxUploadSize`` in ``.streamlit/config.toml``).
``PPNN_APP_MAX_POINTS``    most points drawn per scatter-like trace (default 20000).
``PPNN_APP_DATASETS``      comma list of default data sets shown (default: all).
``PPNN_APP_BENCH_DIR``     benchmark results folder (default ``bench``; ``*.json``).
``PPNN_APP_N_BOOT``        bootstrap replicates of the RMSE bands (default 32; 0: none).
``PPNN_APP_IMAGING_PROTONS`` default primaries of the Imaging page (default 200000;
                           tests set it small).
=========================  ==========================================================
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from ppnn.core.errors import PPNNError

__all__ = ["AppSettings", "REPO_ROOT", "display_path"]

#: the repository root (``app.py`` lives here); relative paths are resolved against it
REPO_ROOT = Path(__file__).resolve().parents[2]


def display_path(path: Path | str) -> str:
    """``path`` as the pages show it: relative to the project (``data/tracks``) when inside it,
    else as configured (an absolute ``PPNN_APP_*`` folder elsewhere)."""
    p = Path(path)
    try:
        return p.resolve().relative_to(REPO_ROOT).as_posix() or "."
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
    return path if path.is_absolute() else REPO_ROOT / path


@dataclass(frozen=True)
class AppSettings:
    """Knobs of the app; build with :meth:`from_env`.

    Attributes
    ----------
    data_dir, model_dir : Path
        Where track sets (``*.h5``) and model folders live.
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
    """

    data_dir: Path
    model_dir: Path
    protons: int | None = None
    max_upload_bytes: int = 200 * 1024 * 1024
    max_plot_points: int = 20_000
    dataset_names: tuple[str, ...] | None = field(default=None)
    n_boot: int = 32
    bench_dir: Path = REPO_ROOT / "bench"
    imaging_protons: int = 200_000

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
        )
