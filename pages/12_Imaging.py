"""Imaging: proton radiographs and CT slices of voxel phantoms along each estimator's paths."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, imaging_view, panels, shell

ctx = shell.page_setup("imaging", "Imaging", show=())
st.session_state.setdefault("imaging_protons", ctx.settings.imaging_protons)
st.caption("Ideal scanner, 200 MeV, full physics; one simulation binned along every chosen path "
           "(docs/imaging.md). Radiograph: each proton's WEPL at the pixel where its path crosses the depth "
           "plane; CT: distance-driven filtered back-projection over 360 degrees.")



def _mode_changed() -> None:
    """A new mode starts on its own first phantom (a CT of the CTP404, not of a bar pattern)."""
    st.session_state["imaging_phantom"] = imaging_view.PHANTOMS_BY_MODE[st.session_state["imaging_mode"]][0]


def _compute() -> None:
    """The mode and phantom of the images shown are those of the last Compute."""
    st.session_state["imaging_run"] = (st.session_state["imaging_mode"], st.session_state["imaging_phantom"])


mode = st.radio("Mode", list(imaging_view.MODES), horizontal=True, key="imaging_mode", on_change=_mode_changed,
                format_func={"radiograph": "radiograph", "ct": "CT slice"}.get)
options = imaging_view.PHANTOMS_BY_MODE[mode]
if st.session_state.get("imaging_phantom") not in options:
    st.session_state["imaging_phantom"] = options[0]
st.session_state.setdefault("imaging_run", (mode, st.session_state["imaging_phantom"]))
with st.form("imaging_form"):
    c2, c3 = st.columns(2)
    c2.selectbox("Phantom", list(options), key="imaging_phantom",
                 help="ctp404: water cylinder with 8 tissue inserts in a 200 mm water box; ctp404-air: the "
                      "CTP404 module in air; spiral-rods: aluminium rods on a spiral in a water cylinder in air; "
                      "resolution_d*: Al edge and line pairs at 50/100/150 mm depth")
    methods = c3.multiselect("Path estimators", list(imaging_view.IMAGING_METHODS), key="imaging_methods",
                             format_func=imaging_view.IMAGING_LABELS.get)
    c4, c5, c6, c7 = st.columns(4)
    protons = c4.number_input("Protons", min_value=100, max_value=20_000_000, step=100_000, key="imaging_protons")
    depth = c5.number_input("Depth (mm, radiograph)", min_value=1.0, max_value=199.0, step=10.0,
                            key="imaging_depth_mm", help="depth of the binning plane")
    angles = c6.number_input("Angles (CT)", min_value=2, max_value=360, step=6, key="imaging_angles",
                             help="projections over 360 degrees (CT)")
    seed = c7.number_input("Seed", min_value=0, max_value=2**20 - 1, step=1, key="imaging_seed")
    st.form_submit_button("Compute", on_click=_compute)

mode, phantom = st.session_state["imaging_run"]
args = (mode, phantom, tuple(m for m in imaging_view.IMAGING_METHODS if m in methods), int(protons), float(depth),
        int(angles), int(seed))
result = None
slot = st.empty()
with slot.container():
    bar, cb = panels.progress_bar(f"Simulating {int(protons):,} protons ({phantom}, {mode}):")
    with panels.user_errors("imaging"):
        result = cached.imaging_run(*args, _progress=cb)
slot.empty()
if result is None:
    st.stop()

figs = None
with panels.user_errors("imaging figures"):
    figs = cached.imaging_figures(args, result)
if figs is None:
    st.stop()
slug = f"imaging-{mode}-{phantom}"
st.caption(f"{int(protons):,} protons, seed {int(seed)}"
           + (f", {int(angles)} angles" if mode == "ct" else f", binned at {float(depth):g} mm depth"))
panels.show_view(f"{slug}-images", figs["images"], page="imaging", title="Images on one colour scale")
panels.show_view(f"{slug}-difference", figs["difference"], page="imaging", title="Image minus truth")

cols, rows, row_name, _label = figs["axes"]
lo, hi = float(rows.min()), float(rows.max())
step = float(rows[1] - rows[0]) if rows.size > 1 else 1.0
if not lo <= float(st.session_state.get("imaging_profile_mm", lo - 1)) <= hi:
    st.session_state["imaging_profile_mm"] = float(rows[rows.size // 2])
at = st.slider(f"Profile line ({row_name}, mm)", min_value=lo, max_value=max(hi, lo + step), step=step,
               key="imaging_profile_mm")
with panels.user_errors("profile"):
    panels.show_view(f"{slug}-profile", cached.imaging_profile_fig(args, result, float(at)), page="imaging",
                     title="Profile")

if figs["mtf"].figure is not None:
    panels.show_view(f"{slug}-mtf", figs["mtf"], page="imaging", title="MTF")
else:
    st.caption(figs["mtf"].note)
if figs["rsp"].figure is not None:
    panels.show_view(f"{slug}-rsp", figs["rsp"], page="imaging", title="RSP per insert")
    st.dataframe(figs["rsp"].table, hide_index=True)

st.subheader("Images as files")
done = list(result["images"])
pick = st.selectbox("Method", done, key="imaging_export_method", format_func=imaging_view.IMAGING_LABELS.get)
e1, e2, _ = st.columns([1, 1, 6])
e1.download_button("⬇ HDF5", data=lambda: cached.imaging_export(args, result, pick, "h5"),
                   file_name=f"{slug}-{pick}.h5", mime="application/x-hdf5", key="imaging_dl_h5",
                   on_click="ignore", help="the library's file (ppnn radiograph / ppnn ct --out)")
e2.download_button("⬇ MetaImage", data=lambda: cached.imaging_export(args, result, pick, "mha"),
                   file_name=f"{slug}-{pick}.mha", mime="application/octet-stream", key="imaging_dl_mha",
                   on_click="ignore", help="MetaImage .mha for RTK, ITK-SNAP and 3D Slicer")
