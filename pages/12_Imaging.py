"""Imaging: proton radiographs, CT slices and CT volumes of voxel phantoms along each estimator's paths."""

from __future__ import annotations

import streamlit as st

from ppnn.app import imaging_cache as cached
from ppnn.app import imaging_view, panels, shell, uploads, volume_view
from ppnn.core.errors import PPNNError

ctx = shell.page_setup("imaging", "Imaging", show=())
st.session_state.setdefault("imaging_protons", ctx.settings.imaging_protons)
st.caption("Ideal scanner, 200 MeV (forbild-head, forbild-head-3d: 230 MeV), full physics; one simulation binned along every "
           "chosen path (docs/imaging.md). Radiograph: each proton's WEPL at the pixel where its path crosses the "
           "depth plane; CT: distance-driven filtered back-projection over 360 degrees; CT volume: RTK's FDK "
           "(parallel or cone beam) of the projections binned at the plane through the axis or at every depth, as "
           "`ppnn ct --volume`.")


def _mode_changed() -> None:
    """A new mode starts on its own first phantom (a CT of the CTP404, not of a bar pattern)."""
    st.session_state["imaging_phantom"] = imaging_view.PHANTOMS_BY_MODE[st.session_state["imaging_mode"]][0]


def _compute() -> None:
    """The mode and phantom of the images shown are those of the last Compute."""
    st.session_state["imaging_run"] = (st.session_state["imaging_mode"], st.session_state["imaging_phantom"])


def _volume_inputs() -> tuple[int, int, int]:
    """The CT volume's sliders (inside the form): protons, angles, slices."""
    lo, hi, step = volume_view.VOLUME_PROTONS
    st.session_state.setdefault("imaging_vol_protons", min(max(ctx.settings.imaging_protons, lo), hi) // step * step)
    c4, c5, c6 = st.columns(3)
    n = c4.slider("Protons (volume)", min_value=lo, max_value=hi, step=step, key="imaging_vol_protons",
                  help="primaries over all angles and slices")
    a = c5.slider("Angles (volume)", *volume_view.VOLUME_ANGLES, key="imaging_vol_angles",
                  help="projections over 360 degrees")
    k = c6.slider("Slices (volume)", *volume_view.VOLUME_SLICES, key="imaging_vol_slices",
                  help=f"rows in y of {volume_view.VOLUME_VOXEL_MM:g} mm, centred on the phantom")
    c7, c8 = st.columns(2)
    c7.radio("Beam (volume)", list(volume_view.VOLUME_BEAMS), horizontal=True, key="imaging_vol_beam",
             help=f"parallel, or a cone from a point source {volume_view.VOLUME_SOURCE_DISTANCE_MM:g} mm upstream of "
                  "the axis (RTKConsortium/PCT's default scanner); RTK's FDK with the matching geometry")
    c8.radio("Binning (volume)", list(volume_view.VOLUME_BINNINGS), horizontal=True, key="imaging_vol_binning",
             help="axis: each proton into the pixel its path crosses at the plane through the axis; depth: at "
                  "every depth plane, averaged (distance-driven in x and y; about twice the binning time)")
    return int(n), int(a), int(k)


mode = st.radio("Mode", list(imaging_view.MODES), horizontal=True, key="imaging_mode", on_change=_mode_changed,
                format_func=imaging_view.MODE_LABELS.get)
limit = min(uploads.MAX_CT_UPLOAD_BYTES, ctx.settings.max_upload_bytes)
uploaded = st.session_state.setdefault("imaging_uploads", {})  # upload token -> (ok, saved path or message)
with st.expander("Upload a DICOM CT slice as a phantom"):
    up = st.file_uploader(f"DICOM CT slice (.dcm, at most {limit / 2**20:.0f} MB): it stands in air, HU to "
                          "materials by Schneider 2000, as `--phantom FILE.dcm`", type=["dcm"], key="imaging_upload")
    if up is not None:
        token = f"{up.file_id}:{up.name}:{up.size}"
        if token not in uploaded:
            try:
                uploaded[token] = (True, str(uploads.ingest_ct_phantom(up.name, up.getvalue(),
                                                                       uploads.phantom_upload_dir(), max_bytes=limit)))
                st.session_state["imaging_phantom"] = uploaded[token][1]  # picked: Compute makes its image
            except (PPNNError, ValueError, OSError) as exc:  # the file's fault: one line, never a traceback
                uploaded[token] = (False, str(exc))
        ok, msg = uploaded[token]
        if ok:
            st.success(f"Offered as phantom {imaging_view.uploaded_label(msg)}.")
        else:
            st.error(f"Upload refused: {msg}")
options = imaging_view.PHANTOMS_BY_MODE[mode] + imaging_view.uploaded_phantoms(mode, uploaded.values())
if st.session_state.get("imaging_phantom") not in options:
    st.session_state["imaging_phantom"] = options[0]
hulls = imaging_view.HULL_BY_MODE[mode]
if st.session_state.get("imaging_hull") not in hulls:
    st.session_state["imaging_hull"] = hulls[0]
st.session_state.setdefault("imaging_run", (mode, st.session_state["imaging_phantom"]))
with st.form("imaging_form"):
    c2, c3 = st.columns(2)
    c2.selectbox("Phantom", list(options), key="imaging_phantom", format_func=imaging_view.uploaded_label,
                 help="ctp404: water cylinder with 8 tissue inserts in a 200 mm water box; ctp404-air: the "
                      "CTP404 module in air; spiral-rods: aluminium rods on a spiral in a water cylinder in air; "
                      "forbild-head: the 2-D FORBILD head in air; *-3d (volumes): the CTP404 module's 25 mm height, the "
                      "spiral rods' and the FORBILD head in 3-D, in air; resolution_d*: Al edge and line pairs at "
                      "50/100/150 mm depth; uploaded: a DICOM CT slice in air")
    methods = c3.multiselect("Path estimators", list(imaging_view.IMAGING_METHODS), key="imaging_methods",
                             format_func=imaging_view.IMAGING_LABELS.get)
    st.radio("Hull", list(hulls), horizontal=True, key="imaging_hull",
             help="the object's hull (objects in air; docs/imaging.md): none: paths over the whole box; known: "
                  "the phantom's own outline (a volume: extruded along y); carve (CT slice): carved from the "
                  "scan's straight lines of air. "
                  "Straight lines in air, the estimator between the hull points; PPNN has no hull model, PPNN+ "
                  "is the learned path for any object there")
    if mode == "volume":
        vol_inputs = _volume_inputs()
        seed = st.number_input("Seed", min_value=0, max_value=2**20 - 1, step=1, key="imaging_seed")
    else:
        c4, c5, c6, c7 = st.columns(4)
        protons = c4.number_input("Protons", min_value=100, max_value=20_000_000, step=100_000,
                                  key="imaging_protons")
        depth = c5.number_input("Depth (mm, radiograph)", min_value=1.0, max_value=199.0, step=10.0,
                                key="imaging_depth_mm", help="depth of the binning plane")
        angles = c6.number_input("Angles (CT)", min_value=2, max_value=360, step=6, key="imaging_angles",
                                 help="projections over 360 degrees (CT)")
        seed = c7.number_input("Seed", min_value=0, max_value=2**20 - 1, step=1, key="imaging_seed")
    st.form_submit_button("Compute", on_click=_compute)

if (st.session_state["imaging_run"][0] == "volume") != (mode == "volume"):
    st.info("Press Compute to make the " + ("volume." if mode == "volume" else "image."))
    st.stop()
if mode == "volume":
    phantom = st.session_state["imaging_run"][1]
    vargs = (phantom, tuple(m for m in imaging_view.IMAGING_METHODS if m in methods), *vol_inputs, int(seed),
             st.session_state["imaging_vol_beam"], st.session_state["imaging_vol_binning"],
             st.session_state["imaging_hull"])
    vol = panels.run_with_progress(f"Simulating {vol_inputs[0]:,} protons ({phantom}, CT volume):", "CT volume",
                                   lambda cb: cached.volume_run(*vargs, _progress=cb))
    if vol is None:  # the error stays, the bar goes
        st.stop()
    st.caption(volume_view.volume_caption(vol))
    if vol["left_out"]:
        st.info("Left out: " + "; ".join(f"{imaging_view.IMAGING_LABELS[m]}: {why}" for m, why in vol["left_out"].items()))
    at_mm = []
    for col, (axis, lo, hi, step, mid) in zip(st.columns(3), volume_view.cursor_sliders(vol)):
        if not lo <= float(st.session_state.get(f"imaging_vol_{axis}_mm", lo - 1)) <= hi:
            st.session_state[f"imaging_vol_{axis}_mm"] = mid
        at_mm.append(col.slider(f"Cursor {axis} (mm)", min_value=lo, max_value=max(hi, lo + step), step=step,
                                key=f"imaging_vol_{axis}_mm",
                                help="the plane shown at this position; its line on the other two views"))
    views = None
    with panels.user_errors("CT volume figures"):
        views = cached.volume_figures(vargs, vol, volume_view.cursor_of(vol, tuple(at_mm)))
    if views is None:
        st.stop()
    slug = f"imaging-volume-{phantom}"
    panels.show_view(f"{slug}-slices", views["slices"], page="imaging",
                     title="Axial, coronal and sagittal slices (one colour scale per volume)")
    panels.show_view(f"{slug}-error", views["error"], page="imaging", title="Volume minus truth")
    st.subheader("Volume as a file")
    pick = st.selectbox("Volume", volume_view.export_images(vol), key="imaging_vol_export",
                        format_func=volume_view.export_label)
    st.download_button("⬇ MetaImage", data=lambda: cached.volume_export(vargs, vol, pick),
                       file_name=f"{slug}-{pick}.mha", mime="application/octet-stream", key="imaging_vol_dl_mha",
                       on_click="ignore", help="MetaImage .mha (as ppnn ct --volume --mha) for RTK, ITK-SNAP, 3D Slicer")
    st.stop()

mode, phantom = st.session_state["imaging_run"]
hull = str(st.session_state["imaging_hull"])
args = (mode, phantom, tuple(m for m in imaging_view.IMAGING_METHODS if m in methods), int(protons), float(depth),
        int(angles), int(seed), hull)
result = panels.run_with_progress(f"Simulating {int(protons):,} protons ({imaging_view.uploaded_label(phantom)}, "
                                  f"{mode}):", "imaging", lambda cb: cached.imaging_run(*args, _progress=cb))
if result is None:  # the error stays, the bar goes
    st.stop()

if result["left_out"]:
    st.info("Left out: " + "; ".join(f"{imaging_view.IMAGING_LABELS[m]}: {why}" for m, why in result["left_out"].items()))
figs = None
with panels.user_errors("imaging figures"):
    figs = cached.imaging_figures(args, result)
if figs is None:
    st.stop()
slug = f"imaging-{mode}-{imaging_view.phantom_slug(phantom)}"
st.caption(f"{int(protons):,} protons, seed {int(seed)}"
           + (f", {int(angles)} angles" if mode == "ct" else f", binned at {float(depth):g} mm depth")
           + ("" if hull == "none" else f"; hull {hull} (its outline drawn over the images)"))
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
