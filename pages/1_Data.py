"""Data: choose, simulate or upload a track set, and see its summary."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, previews, shell, uploads
from ppnn.app.settings import display_path

ctx = shell.page_setup("data", "Data", show=("dataset",))
# one slot, drawn on every run: the tabs below keep their place (and the open tab) when the message goes
flash_slot = st.empty()
flash = st.session_state.pop("data_flash", None)
if flash:
    flash_slot.success(flash)

tab_summary, tab_sim, tab_upload = st.tabs(["Summary", "Simulate", "Upload"])

# ------------------------------------------------------------------ simulate
with tab_sim:
    st.markdown("Simulate a data set with the built-in condensed-history Monte Carlo "
                "(deterministic for its configuration and seed; cached under "
                f"`{display_path(ctx.settings.data_dir)}`).")
    with st.form("data_sim_form"):
        c1, c2, c3 = st.columns(3)
        phantom = c1.selectbox("Phantom", ["water", "slab"], key="data_sim_phantom",
                               help="water: water of the thickness below (default 200 mm); slab: 2 cm water, 7 cm skull, 2 cm bone, 7 cm skull, 2 cm water")
        energy = c2.number_input("Beam energy (MeV)", min_value=70.0, max_value=350.0, step=10.0,
                                 key="data_sim_energy_MeV")
        physics = c3.selectbox("Physics", ["full", "em"], key="data_sim_physics",
                               help="em: electromagnetic only; full: with nuclear interactions")
        c4, c5, c6 = st.columns(3)
        thickness = c4.number_input("Water thickness (mm)", min_value=20.0, max_value=300.0, step=10.0,
                                    key="data_sim_thickness_mm",
                                    help="thickness of the water phantom (ppnn simulate --thickness-mm); "
                                         "the slab phantom is always 200 mm")
        protons = c5.number_input("Protons", min_value=100, max_value=2_000_000, step=10_000, key="data_sim_protons")
        seed = c6.number_input("Seed", min_value=0, max_value=2**31 - 1, step=1, key="data_sim_seed")
        go_sim = st.form_submit_button("Simulate")
    if go_sim:
        bar, cb = panels.progress_bar("Simulating:")
        with panels.user_errors("simulation"):
            path = cached.simulate_custom(phantom=phantom, energy_MeV=energy, physics=physics,
                                          n_protons=int(protons), seed=int(seed), settings=ctx.settings, progress=cb,
                                          thickness_mm=float(thickness) if phantom == "water" else None)
            st.session_state["g_dataset"] = f"file:{path.name}"
            st.session_state["data_flash"] = f"Simulated {path.name}; it is now the selected data set."
            st.rerun()  # the sidebar and the summary pick the new file up
        bar.empty()

# ------------------------------------------------------------------ upload
with tab_upload:
    limit_mb = ctx.settings.max_upload_bytes / 2**20
    st.markdown(f"Upload a track set (HDF5, the format of `docs/`) or a GATE phase-space ROOT file. "
                f"Limit {limit_mb:.0f} MB. A file is validated before it is saved; "
                "an existing file is never replaced.")
    up = st.file_uploader("Track set (.h5) or GATE ROOT (.root)", type=["h5", "hdf5", "root"],
                          key="data_upload_file")
    gate_energy = st.number_input("Beam energy of a GATE file (MeV)", min_value=1.0, max_value=500.0,
                                  value=200.0, key="data_upload_gate_energy")
    done = st.session_state.setdefault("data_upload_done", {})
    if up is not None:
        token = f"{up.file_id}:{up.name}:{up.size}"
        if token not in done:
            try:
                if up.size > ctx.settings.max_upload_bytes:
                    uploads.check_upload(up.name, up.size, allowed_suffixes=(".h5", ".hdf5", ".root"),
                                         max_bytes=ctx.settings.max_upload_bytes)
                data = up.getvalue()
                if up.name.lower().endswith(".root"):
                    with st.spinner("Importing GATE phase space ..."):
                        path = uploads.ingest_gate_root(up.name, data, ctx.settings.data_dir,
                                                        max_bytes=ctx.settings.max_upload_bytes,
                                                        energy_MeV=float(gate_energy))
                else:
                    path = uploads.ingest_trackset(up.name, data, ctx.settings.data_dir,
                                                   max_bytes=ctx.settings.max_upload_bytes)
                done[token] = ("ok", path.name)
                st.session_state["g_dataset"] = f"file:{path.name}"
                st.rerun()  # the sidebar and the summary pick the new file up
            except Exception as exc:  # any failure is the file's fault here: report, never a traceback
                msg = str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
                done[token] = ("error", msg)
        status, msg = done[token]
        if status == "ok":
            st.success(f"Saved as {msg}; it is now the selected data set (see Summary).")
        else:
            st.error(f"Upload refused: {msg}")

# ------------------------------------------------------------------ summary
with tab_summary:
    entry = next((d for d in ctx.datasets if d.key == st.session_state.get("g_dataset")), ctx.dataset)
    if entry is None:
        st.info("No data set yet: simulate or upload one.")
    elif not entry.exists:
        st.info(f"Default data set **{entry.default_name}** "
                + ("was simulated with other physics or settings: it is simulated again." if entry.stale
                   else "has not been generated yet."))
        if st.button("Generate it now", key="data_generate"):
            panels.ensure_dataset_ui(ctx, entry)
            st.rerun()
    else:
        with panels.user_errors(f"data set {entry.path.name}"):
            s = cached.summary(cached.stamp(entry.path))
            ph = s.get("phantom") or {}
            st.subheader(entry.label)
            c = st.columns(5)
            c[0].metric("Tracks kept", f"{s['n_tracks']:,}")
            c[1].metric("Protons simulated", f"{s['protons_simulated']:,}")
            c[2].metric("Beam energy", f"{s['energy_MeV']:g} MeV")
            c[3].metric("Thickness", f"{s['thickness_mm']:g} mm")
            c[4].metric("Planes", f"{s['n_planes']}")
            st.caption(f"phantom **{ph.get('name', '?')}**, physics **{s['physics']}**, source {s['source']}, "
                       f"seed {s['seed']}, ppnn {s.get('software_version', '?')}")
            left, right = st.columns(2)
            left.markdown("**Energies and exit angles**")
            left.dataframe(previews.summary_table(s), hide_index=True)
            right.markdown("**Nuclear interactions** (fraction of kept tracks)")
            nf = s.get("nuclear_fractions") or {}
            nc = s.get("nuclear_counts") or {}
            right.dataframe([{"kind": k, "tracks": nc.get(k), "fraction": nf.get(k)} for k in nf], hide_index=True)
            n_show = st.slider("Tracks to preview", 1, 50, key="data_n_tracks_shown")
            t = cached.first_tracks(cached.stamp(entry.path), int(n_show))
            df, fig = previews.track_preview(t["z_mm"], t["x_mm"])
            panels.show_figure(f"tracks-preview-{entry.path.stem}", fig, df, page="data",
                               title="First tracks", note=f"first {t['x_mm'].shape[0]} tracks of {s['n_tracks']:,}")
