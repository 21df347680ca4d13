"""Cluster run: a ``ppnn scan`` job on a Dask cluster: progress per stage, the dashboard link, the result."""

from __future__ import annotations

import json

import streamlit as st

from ppnn.app import panels, cluster_view, shell

ctx = shell.page_setup("scan", "Cluster run on Dask", show=())
st.session_state.setdefault("scan_workers", cluster_view.default_workers())
st.caption("A simulated scan of 200 mm of water at 200 MeV run like `ppnn scan` (docs/distributed.md): simulate in chunks "
           "with independent random streams, reconstruct and bin the RMSE per depth as exact integer sums, reduce "
           "them in a fixed tree. The result is the same bytes for any number of workers and any chunking.")

with st.form("scan_form"):
    c1, c2, c3, c4 = st.columns(4)
    protons = c1.number_input("Protons", min_value=100, max_value=cluster_view.MAX_PROTONS, step=50_000,
                              key="scan_protons")
    physics = c2.radio("Physics", list(cluster_view.SCAN_PHYSICS), horizontal=True, key="scan_physics",
                       help="full: multiple scattering, energy loss and nuclear interactions; em: no nuclear")
    method = c3.selectbox("Path estimator", list(cluster_view.SCAN_METHODS), key="scan_method",
                          help="PPNN needs a model: ppnn scan --method ppnn --model DIR")
    seed = c4.number_input("Seed", min_value=0, max_value=2**31 - 1, step=1, key="scan_seed")
    c5, c6 = st.columns([1, 3])
    per_task = c5.number_input("Protons per task", min_value=100, max_value=1_000_000, step=5_000,
                               key="scan_protons_per_task", help="the chunking: one Dask task per chunk")
    fused = c6.toggle("Fuse the stages (write no tracks)", key="scan_fused",
                      help="on: simulate, reconstruct and bin in one task per chunk; off: a track store first, "
                           "then a reconstruct+bin stage (same result)")
    c7, c8, c9 = st.columns([2, 1, 2])
    mode = c7.radio("Cluster", list(cluster_view.CLUSTER_MODES), horizontal=True, key="scan_cluster",
                    format_func={"local": "LocalCluster on this machine", "scheduler": "a running scheduler"}.get)
    workers = c8.number_input("Workers (LocalCluster)", min_value=1, max_value=256, step=1, key="scan_workers",
                              help=f"default: one per core ({cluster_view.default_workers()} here)")
    scheduler = c9.text_input("Scheduler address", key="scan_scheduler", placeholder="tcp://HOST:PORT",
                              help="its workers need this package and must see the output folder")
    out = st.text_input("Output folder (optional)", key="scan_out", placeholder="empty: a temporary folder",
                        help="a folder every worker sees; the scan resumes there from the chunks of an "
                             "interrupted run; empty: a temporary folder removed after the run")
    go = st.form_submit_button("Run")

if not cluster_view.dashboard_available():
    st.caption("Installing bokeh (`pip install bokeh`) enables the Dask dashboard link.")

if go:
    request = None
    with panels.user_errors("scan"):
        request = cluster_view.ScanRequest(protons=int(protons), physics=physics, method=method, seed=int(seed),
                                        protons_per_task=int(per_task), fused=bool(fused), cluster=mode,
                                        workers=int(workers), scheduler=scheduler, out=out)
    if request is not None:
        st.session_state.pop("scan_outcome", None)
        link = st.empty()
        link.caption("Starting the cluster ...")
        bars = cluster_view.StageBars(lambda text: st.progress(0.0, text=text))

        def on_connect(_client, info) -> None:
            where = f"{info.workers} workers, {info.threads} threads, scheduler {info.scheduler}"
            if info.dashboard_link:
                link.markdown(f"Running on {where}. Dask dashboard: [{info.dashboard_link}]({info.dashboard_link})")
            else:
                link.markdown(f"Running on {where} (no dashboard)")

        outcome = None
        with panels.user_errors("scan"):
            outcome = cluster_view.run_job(request, progress=bars, on_connect=on_connect)
        link.caption("The cluster was closed after the run." if bars.state else "")
        if outcome is not None:
            st.session_state["scan_outcome"] = outcome

outcome = st.session_state.get("scan_outcome")
if outcome is None:
    st.stop()

r = outcome.result
summary = cluster_view.run_summary(outcome)
st.success(f"{r.n_tracks:,} tracks binned ({outcome.request.method} on {summary['backend']}), mean interior RMSE "
           f"{r.mean_interior_rmse_mm:.4f} mm, {summary['workers']} workers, {summary['seconds']:.1f} s"
           + (f"; files in `{outcome.out}`" if outcome.out else ""))
panels.show_view("scan-rmse", cluster_view.result_view(r, outcome.request.method), page="scan",
                 title="RMSE vs depth (scan)")
st.dataframe([{"": k, "value": str(v)} for k, v in summary.items()], hide_index=True)
st.markdown("The same job from the command line (the same bytes of `result.*`):")
st.code("ppnn " + " ".join(outcome.request.cli_args(outcome.out or "OUT")), language="bash")
cols = st.columns([1, 1, 1, 5])
for col, name in zip(cols, cluster_view.RESULT_FILES):
    col.download_button(f"⬇ {name}", data=outcome.files[name], file_name=name, key=f"scan_dl_{name.replace('.', '_')}",
                        mime="application/json" if name.endswith(".json") else "application/octet-stream",
                        on_click="ignore")
with st.expander("run.json (cluster, stages, timings, peak memory)"):
    st.json(json.loads(outcome.files["run.json"]))
