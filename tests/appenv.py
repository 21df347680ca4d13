"""A small, self-contained app environment (tests, screenshots, demos).

:func:`prepare_app_env` fills a folder with small default data sets (simulated
with ``protons`` primaries by ``ppnn.sim.datasets.ensure_dataset``, so they carry
the physics fingerprint the app checks), a copy of the shipped models (or 2-epoch
models trained on the small sets where none is shipped for 200 / 230 MeV), and a
benchmark result, and returns the ``PPNN_APP_*`` environment that points the app
at it (the Dose page's results file, ``dose/dose.json``, is not written). Nothing under ``data/`` is written.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from ppnn.app import discovery
from ppnn.app.settings import AppSettings
from ppnn.nn.shipped import SHIPPED_MODELS_DIR
from ppnn.nn.training import TrainConfig, train_to_dir
from ppnn.sim.datasets import DEFAULT_DATASETS, ensure_dataset

__all__ = ["prepare_app_env", "write_ct_dicom", "write_ct_series", "run_page", "assert_clean"]


def write_ct_dicom(path: Path, *, n: int = 32, pixel_mm: float = 2.0, radius_mm: float = 20.0,
                   modality: str = "CT", position_mm: tuple[float, float, float] | None = None,
                   disc_hu: float = 0.0) -> Path:
    """Write a small DICOM image with pydicom: ``n`` x ``n`` pixels of ``pixel_mm``, a disc of ``disc_hu``
    (default 0 HU, water) of ``radius_mm`` centred in air (-1000 HU), stored as uint16 with
    RescaleIntercept -1024; ``modality`` other than CT makes a file the CT loader refuses;
    ``position_mm``: the slice's ImagePositionPatient (axial ImageOrientationPatient), a slice of a
    series.  Returns ``path``."""
    import numpy as np
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

    c = (np.arange(n) - (n - 1) / 2) * pixel_mm
    zz, xx = np.meshgrid(c, c, indexing="ij")
    hu = np.where(np.hypot(xx, zz) <= radius_mm, disc_hu, -1000.0)
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = CTImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = CTImageStorage, meta.MediaStorageSOPInstanceUID
    ds.Modality = modality
    ds.Rows = ds.Columns = n
    ds.PixelSpacing = [pixel_mm, pixel_mm]
    ds.RescaleSlope, ds.RescaleIntercept = 1, -1024
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
    ds.PixelData = (hu + 1024).astype("<u2").tobytes()
    if position_mm is not None:
        ds.ImagePositionPatient = [float(a) for a in position_mm]
        ds.ImageOrientationPatient = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    ds.save_as(path, enforce_file_format=True)
    return Path(path)


def write_ct_series(folder: Path, positions_mm: list[float], radii_mm: list[float], *, n: int = 16,
                    pixel_mm: float = 2.0, disc_hu: float = 0.0) -> list[Path]:
    """Write a DICOM CT series with pydicom: one slice of :func:`write_ct_dicom` per position (the slice
    normal's coordinate, mm) with its disc radius; file names in the reverse order of the positions (a
    reader must sort by position).  Returns the files in the order of ``positions_mm``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    k = len(positions_mm)
    return [write_ct_dicom(folder / f"s{k - i:03d}.dcm", n=n, pixel_mm=pixel_mm, radius_mm=r, disc_hu=disc_hu,
                           position_mm=(0.0, 0.0, z)) for i, (z, r) in enumerate(zip(positions_mm, radii_mm))]


def prepare_app_env(root: Path, *, protons: int = 4000, n_boot: int = 8,
                    datasets: tuple[str, ...] = ("water200_full", "water230_full"),
                    bench: dict | None = None, train_epochs: int = 2,
                    imaging_protons: int = 3000) -> dict[str, str]:
    """Prepare ``root`` and return the environment variables for the app.

    Parameters
    ----------
    root : Path
        Empty or reusable folder (``tracks/``, ``models/``, ``bench/`` are created).
    protons : int
        Primaries per default data set (``PPNN_APP_PROTONS``).
    n_boot : int
        Bootstrap replicates (``PPNN_APP_N_BOOT``).
    datasets : tuple of str
        Default data sets simulated up front (others are simulated by the app on demand).
    bench : dict, optional
        A benchmark result written to ``bench/timing.json`` (format of
        :mod:`ppnn.analysis.timing_figures`); by default a small illustrative one is written.
    train_epochs : int
        Epochs of the stand-in models trained where no model is shipped (2: fast, poor).
    imaging_protons : int
        Default primaries of the Imaging page (``PPNN_APP_IMAGING_PROTONS``).
    """
    root = Path(root)
    env = {
        "PPNN_APP_PROTONS": str(int(protons)),
        "PPNN_APP_DATA_DIR": str(root / "tracks"),
        "PPNN_APP_MODEL_DIR": str(root / "models"),
        "PPNN_APP_SHIPPED_MODELS": "0",  # only the models copied here: tests move them aside
        "PPNN_APP_BENCH_DIR": str(root / "bench"),
        "PPNN_APP_N_BOOT": str(int(n_boot)),
        "PPNN_APP_IMAGING_PROTONS": str(int(imaging_protons)),
        "PPNN_APP_DOSE_RESULTS": str(root / "dose" / "dose.json"),  # absent: a test writes it where it needs it
    }
    s = AppSettings.from_env(env)
    for d in (s.data_dir, s.model_dir, s.bench_dir):
        d.mkdir(parents=True, exist_ok=True)
    for name in datasets:
        ensure_dataset(name, s.data_dir, n_protons=int(protons))

    shipped = [m for m in discovery.list_models(SHIPPED_MODELS_DIR) if m.error is None]
    for m in shipped:
        if not (s.model_dir / m.name).exists():
            shutil.copytree(m.path, s.model_dir / m.name)
    have = {m.energy_MeV for m in discovery.list_models(s.model_dir) if m.error is None}
    for name in ("water200_full", "water230_full"):
        if float(DEFAULT_DATASETS[name].energy_MeV) in have:
            continue
        path = ensure_dataset(name, s.data_dir, n_protons=int(protons))
        train_to_dir(path, s.model_dir / f"ppnn-small-{name}",
                     TrainConfig.from_recipe("fast", epochs=int(train_epochs), seed=0), progress=False)
        have.add(float(DEFAULT_DATASETS[name].energy_MeV))

    result = bench or {
        "n_tracks": 100_000, "repeats": 3, "note": "illustrative numbers written by prepare_app_env",
        "methods": {m: {"min_s": t, "median_s": 1.1 * t, "max_s": 1.3 * t}
                    for m, t in (("mlp", 0.2), ("ppnn", 0.3), ("slp", 0.01))},
    }
    (s.bench_dir / "timing.json").write_text(json.dumps(result, indent=1))
    return env


def run_page(page: str, state: dict | None = None):
    """The real app under Streamlit's AppTest on ``page`` (a path under ``pages/``), with the session
    state ``state`` set first and no data set chosen; the run AppTest."""
    from streamlit.testing.v1 import AppTest

    at = AppTest.from_file(str(Path(__file__).resolve().parents[1] / "app.py"), default_timeout=240)
    at.session_state["g_dataset"] = None
    for k, v in (state or {}).items():
        at.session_state[k] = v
    at.switch_page(page).run()
    return at


def assert_clean(at) -> None:
    """No exception box and no error message on the page."""
    assert not at.exception, [e.value for e in at.exception]
    assert not at.error, [e.value for e in at.error]
