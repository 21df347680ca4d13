"""Scanner: pick or edit a proton CT scanner, simulate a small set, compare the estimators on what it measures."""

from __future__ import annotations

import dataclasses

import streamlit as st

from ppnn.app import cached_studies, panels, scanner_view, shell

ctx = shell.page_setup("scanner", "Scanner", show=())
FIELDS = [f.name for f in dataclasses.fields(scanner_view.ScannerEdit)]


def _load_defaults() -> None:
    """The edit fields take the values of the picked shipped scanner (on a change of the pick)."""
    for k, v in dataclasses.asdict(scanner_view.edit_defaults(st.session_state["scanner_base"])).items():
        st.session_state[f"scanner_{k}"] = v


st.session_state.setdefault("scanner_base", "silicon-strip")
if any(f"scanner_{k}" not in st.session_state for k in FIELDS):
    _load_defaults()
# a few 10^4 protons by default; PPNN_APP_PROTONS (small test and demo environments) lowers it
default_protons = min(20_000, max(500, ctx.settings.protons or 20_000))
for key, value in (("scanner_edit", False), ("scanner_protons", default_protons), ("scanner_seed", 1),
                   ("scanner_physics", "full"), ("scanner_methods", ["mlp-meas", "mlp-tracker", "ppnn-measured",
                                                                       "ppnn-study"]),
                   ("scanner_cut", "no cut"), ("scanner_sweep_parameter", "sigma_p_mm"),
                   ("scanner_sweep_metric", "mean_rmse_mm"), ("scanner_sweep_cut", "3 sigma")):
    st.session_state.setdefault(key, value)

st.caption(f"{scanner_view.ENERGY_MEV:g} MeV protons through {scanner_view.THICKNESS_MM:g} mm of water; every "
           "estimator is fed what the scanner measured (tracker lines extrapolated to the faces, the detector's "
           "energy) and compared with the true path (docs/scanner.md).")
c1, c2 = st.columns([2, 3])
c1.selectbox("Scanner", list(scanner_view.SCANNERS), key="scanner_base", on_change=_load_defaults,
             help="ppnn/sim/scanners/*.toml; editing starts from its values")
c2.toggle("Edit parameters", key="scanner_edit",
          help="two x-y silicon planes per side, all alike; the shipped scanner's gap is kept")

with st.form("scanner_form"):
    if st.session_state["scanner_edit"]:
        e = st.columns(4)
        e[0].number_input("sigma_p (mm)", min_value=0.0, max_value=5.0, step=0.01, format="%.4f",
                          key="scanner_sigma_p_mm", help="position resolution of every plane")
        e[1].number_input("x/X0 per plane (%)", min_value=0.0, step=0.1, format="%.3f",
                          key="scanner_x_over_X0_percent", help="silicon; at most 50 %")
        e[2].number_input("Inner plane distance (mm)", min_value=0.0, step=10.0, key="scanner_inner_distance_mm",
                          help="from the phantom face, both sides")
        e[3].number_input("Pair spacing (mm)", min_value=0.0, step=10.0, key="scanner_pair_spacing_mm")
        b = st.columns(4)
        b[0].number_input("Energy resolution (%)", min_value=0.0, step=0.5, key="scanner_energy_resolution_percent")
        b[1].selectbox("Beam", list(scanner_view.BEAM_KINDS), key="scanner_beam_kind",
                       help="pencil: one spot; parallel: broad beam along z; cone: point source; scanned: spot grid")
        b[2].number_input("Divergence sigma (mrad)", min_value=0.0, step=1.0, key="scanner_divergence_mrad",
                          help="pencil, parallel, scanned")
        b[3].number_input("Spot / source size sigma (mm)", min_value=0.0, step=0.5, key="scanner_spot_sigma_mm")
        f = st.columns(4)
        f[0].number_input("Field width (mm)", min_value=0.0, step=10.0, key="scanner_field_mm",
                          help="parallel, cone, scanned (x and y)")
        f[1].number_input("Source distance (mm)", min_value=0.0, step=100.0, key="scanner_source_distance_mm",
                          help="cone: upstream of the entrance face, beyond the farthest plane")
        f[2].number_input("Spot spacing (mm)", min_value=0.0, step=5.0, key="scanner_spot_spacing_mm",
                          help="scanned: grid pitch")
    r = st.columns(4)
    r[0].number_input("Protons", min_value=500, max_value=200_000, step=5000, key="scanner_protons")
    r[1].number_input("Seed", min_value=0, max_value=2**20 - 1, step=1, key="scanner_seed")
    r[2].radio("Physics", list(scanner_view.PHYSICS), horizontal=True, key="scanner_physics")
    st.form_submit_button("Simulate")

base = st.session_state["scanner_base"]
edit = tuple(st.session_state[f"scanner_{k}"] for k in FIELDS) if st.session_state["scanner_edit"] else None
protons, seed, physics = int(st.session_state["scanner_protons"]), int(st.session_state["scanner_seed"]), \
    st.session_state["scanner_physics"]
run = panels.run_with_progress(f"Simulating {protons:,} protons through {base}{' (edited)' if edit else ''}:",
                               "scanner", lambda cb: cached_studies.scanner_run(base, edit, protons, seed, physics,
                                                                                _progress=cb))
if run is None:
    st.stop()
sc, ts = run
st.caption(f"{sc.name}: {sc.description or 'no description'}; {ts.n_tracks:,} of {protons:,} protons detected, "
           f"seed {seed}, {physics} physics; energy resolution {sc.energy_detector.resolution_percent:g} %, "
           f"beam {sc.beam.kind if sc.beam else 'pencil (the run default)'}")
if sc.has_planes:
    st.dataframe(cached_studies.scanner_planes((base, edit), sc), hide_index=True)

m1, m2 = st.columns([3, 1])
methods = m1.multiselect("Methods", list(scanner_view.PAGE_METHODS), key="scanner_methods",
                         format_func=scanner_view.METHOD_LABELS.get)
cut = m2.radio("Cut", list(scanner_view.CUTS), horizontal=True, key="scanner_cut",
               help="3 sigma on the measured exit energy and angle differences")
res = None
with panels.user_errors("RMSE"):
    res = cached_studies.scanner_rmse((base, edit, protons, seed, physics), ts, tuple(methods), cut,
                              str(scanner_view.COMPARISON_MODELS_DIR), ctx.settings.n_boot)
if res is not None:
    view, models, degradation = res
    missing = [scanner_view.METHOD_LABELS[m] for m in methods if m.startswith("ppnn") and m not in models]
    note = ", ".join(f"{scanner_view.METHOD_LABELS[m]}: {name}" for m, name in models.items() if m in methods)
    if missing:
        note += (("; " if note else "") + f"no model for {', '.join(missing)} ({physics} physics"
                 f"{', this scanner' if base != 'ideal' else ''})")
    panels.show_view(f"scanner-rmse-{base}", view, page="scanner", title="RMSE vs depth on measured data",
                     note=note or None)
    if degradation is not None:
        panels.show_view(f"scanner-degradation-{base}", degradation, page="scanner",
                         title="PPNN trained on ideal data vs on the scanner",
                         note="lower panel: RMSE divided by the tracker-aware MLP's")

st.subheader("Tracker and beam sweeps")
sweep_df, sweep_note = cached_studies.scanner_sweeps()
s1, s2, s3 = st.columns(3)
parameter = s1.selectbox("Sweep", ["sigma_p_mm", "x_over_X0"], key="scanner_sweep_parameter",
                         format_func=scanner_view.SWEEP_PARAMETERS.get)
metric = s2.selectbox("RMSE", list(scanner_view.SWEEP_METRICS), key="scanner_sweep_metric",
                      format_func=scanner_view.SWEEP_METRICS.get)
sweep_cut = s3.radio("Sweep cut", list(scanner_view.CUTS), horizontal=True, key="scanner_sweep_cut")
with panels.user_errors("sweep"):
    panels.show_view(f"scanner-sweep-{parameter}", cached_studies.scanner_sweep_fig(parameter, metric, sweep_cut),
                     page="scanner", title="Tracker sweep", note=sweep_note)
    panels.show_view("scanner-divergence", cached_studies.scanner_sweep_fig("divergence_sigma_rad", metric, sweep_cut),
                     page="scanner", title="Beam divergence",
                     note="the effect of the beam's angular spread (pencil beam through the silicon-strip scanner)")
