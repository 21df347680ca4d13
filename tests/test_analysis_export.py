"""Static export: files exist and are valid PNG / SVG / PDF / CSV / zip (one kaleido start)."""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
import zipfile

import pandas as pd
import plotly.graph_objects as go
import pytest

from ppnn.analysis.export import FigureExport, check_export_available, export_all, zip_bytes
from ppnn.core.errors import PPNNError

_REASON = check_export_available()


def _item(fid="fig-test"):
    df = pd.DataFrame({"z_mm": [0.0, 1.0, 2.0], "rmse_mm": [0.0, 1.5, 0.0]})
    fig = go.Figure(go.Scatter(x=df["z_mm"], y=df["rmse_mm"], name="PPNN"))
    fig.update_layout(title="RMSE vs depth (mm)")
    return FigureExport(fid, fig, {"": df, "summary": df.head(1)})


@pytest.mark.skipif(_REASON is not None, reason=f"static export unavailable: {_REASON}")
def test_export_png_svg_pdf_csv_and_zip(tmp_path):
    written = export_all([_item("fig-a"), _item("fig-b")], tmp_path, zip_name="figures.zip")
    names = sorted(p.name for p in written)
    for fid in ("fig-a", "fig-b"):
        for ext in ("png", "svg", "pdf", "csv"):
            assert f"{fid}.{ext}" in names
        assert f"{fid}-summary.csv" in names
    assert (tmp_path / "fig-a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "fig-a.pdf").read_bytes()[:5] == b"%PDF-"
    root = ET.fromstring((tmp_path / "fig-a.svg").read_bytes())
    assert root.tag.endswith("svg")
    assert pd.read_csv(tmp_path / "fig-a.csv")["rmse_mm"].tolist() == [0.0, 1.5, 0.0]
    with zipfile.ZipFile(tmp_path / "figures.zip") as zf:
        assert zf.testzip() is None and "fig-b.pdf" in zf.namelist()
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


def test_tables_only_zip_needs_no_browser_and_ids_are_checked():
    data = zip_bytes([_item("fig-c")], tables_only=True)
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        assert sorted(zf.namelist()) == ["fig-c-summary.csv", "fig-c.csv"]
    with pytest.raises(PPNNError, match="figure id"):
        zip_bytes([_item("../evil")], tables_only=True)
