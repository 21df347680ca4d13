"""Dose: the equal-dose study, the dose each estimator x policy needs for a given RSP noise at matched resolution."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, cached_studies, dose_view, panels, shell
from ppnn.app.settings import display_path

ctx = shell.page_setup("dose", "Dose", show=())
SOURCES = {"shipped": "benchmark results", "new": "a new run"}
st.caption("One simulated CT scan per seed, reconstructed from nested random subsets of its protons along every "
           "estimator's paths with every policy; each image smoothed to the same MTF10, and the dose at which its "
           "RSP noise reaches the target (docs/app.md, ppnn/analysis/dose_study.py).")


def _run_clicked() -> None:
    """A submitted run is shown at once."""
    st.session_state["dose_source"] = "new"


source = st.radio("Results", list(SOURCES), key="dose_source", horizontal=True, format_func=SOURCES.get)

with st.expander("New run"):
    with st.form("dose_form"):
        f1, f2, f3 = st.columns([1, 2, 2])
        f1.selectbox("Phantom", list(dose_view.PHANTOMS), key="dose_phantom",
                     help="a uniform centre (noise disc) and a cortical-bone insert (edge blur)")
        f2.multiselect("Estimators", list(dose_view.METHODS), key="dose_run_methods",
                       format_func=dose_view.METHOD_LABELS.get, help="the reference, MLP x sigma-3, is always run")
        f3.multiselect("Policies", list(dose_view.POLICIES), key="dose_run_policies",
                       help="proton selection per detector bin; oracle uses the Monte Carlo's nuclear flag")
        g1, g2, g3, g4 = st.columns(4)
        g1.number_input("Protons", min_value=10_000, max_value=dose_view.MAX_PROTONS, step=100_000, key="dose_protons",
                        help="primaries of each seed's scan; subsets from a tenth (at most 1e5) up to all")
        g2.number_input("Seeds", min_value=1, max_value=dose_view.MAX_SEEDS, step=1, key="dose_seeds",
                        help="scans with seeds 1 .. N; CIs need at least 2")
        g3.number_input("Pixel (mm)", min_value=0.25, max_value=2.0, step=0.25, key="dose_pixel_mm",
                        help="at 1 mm the MLP does not reach MTF10 5 lp/cm")
        g4.number_input("Angles", min_value=2, max_value=360, step=10, key="dose_angles",
                        help="projections over 360 degrees")
        run = st.form_submit_button("Run", on_click=_run_clicked)
    st.caption("The defaults (1e6 protons, MLP, PPNN and the true path, two policies, one seed, 90 angles, 0.5 mm) "
               "take about 2 min on 2 shared cores; the time grows with protons x seeds.")

if run:
    slot = st.empty()
    with panels.user_errors("new run"):  # outside the slot: the error line stays when the slot is emptied
        req = dose_view.DoseRequest(
            st.session_state["dose_phantom"], tuple(st.session_state["dose_run_methods"]),
            tuple(st.session_state["dose_run_policies"]), int(st.session_state["dose_protons"]),
            int(st.session_state["dose_seeds"]), float(st.session_state["dose_pixel_mm"]),
            int(st.session_state["dose_angles"]))
        with slot.container():
            bar, cb = panels.progress_bar(f"Simulating {req.seeds} scan(s) of {req.protons:,} protons:")
            st.session_state["dose_new"] = (("new", req), cached_studies.dose_run(req, _progress=cb))
    slot.empty()

results, key = None, None
if source == "shipped":
    path = dose_view.results_path(ctx.settings)
    if not path.is_file():
        st.info(f"No benchmark results at {display_path(path)} (`python bench/bench_dose.py` writes them): "
                "make a new run above.")
    else:
        with panels.user_errors("results"):
            key = cached.stamp(path)
            results = cached_studies.dose_file(key)
elif "dose_new" in st.session_state:
    key, results = st.session_state["dose_new"]
else:
    st.info("No new run yet: open 'New run', choose the settings and press Run.")
if results is None:
    st.stop()

methods_all, policies_all = dose_view.result_options(results)
grid = dose_view.range_options(results)
if st.session_state.get("dose_shown") != key:  # other results: every method, policy and dose
    st.session_state.update(dose_shown=key, dose_methods=methods_all, dose_policies=policies_all)
    st.session_state.pop("dose_range", None)  # the slider starts at its value: the whole range
st.caption(dose_view.run_caption(results))
st.info(results.get("answer", ""))
c1, c2 = st.columns(2)
methods = c1.multiselect("Methods", methods_all, key="dose_methods",
                         format_func=lambda m: dose_view.METHOD_LABELS.get(m, m))
policies = c2.multiselect("Policies", policies_all, key="dose_policies")
lo, hi = st.select_slider("Dose range (mGy)", options=grid, value=(grid[0], grid[-1]), key="dose_range",
                          format_func=lambda v: f"{v:g}", help="the x range of the curves")

figs = None
with panels.user_errors("figures"):
    figs = cached_studies.dose_views(key, results, tuple(methods), tuple(policies), (float(lo), float(hi)))
if figs is None:
    st.stop()
panels.show_view(f"dose-{source}-noise-vs-dose", figs["curves"], page="dose", title="RSP noise vs dose",
                 note="diamond: the needed dose at the target noise (open: extrapolated along noise ~ dose^-1/2); "
                      "band: 95 % CI over the seeds")
st.subheader("Needed dose per method x policy")
table = figs["curves"].summary
st.dataframe(table, hide_index=True)
st.download_button("⬇ table CSV", data=table.to_csv(index=False).encode(), file_name=f"dose-{source}-table.csv",
                   mime="text/csv", key="dose_dl_table_csv", on_click="ignore")
panels.show_view(f"dose-{source}-mtf10", figs["mtf"], page="dose", title="Native MTF10")
