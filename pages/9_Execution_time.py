"""Execution time per method (the study's sec:times), from the benchmark results."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, discovery, panels, shell
from ppnn.app.settings import display_path

ctx = shell.page_setup("time", "Execution time", show=())
files = discovery.list_bench_results(ctx.settings.bench_dir)
by_name = {str(p.relative_to(ctx.settings.bench_dir)): p for p in files}
choice = None
if by_name:
    choice = st.selectbox("Benchmark result", list(by_name), key="time_file",
                          help=f"JSON results of `python -m ppnn bench` under {display_path(ctx.settings.bench_dir)}")
else:
    st.info(f"No benchmark result in {display_path(ctx.settings.bench_dir)} (run `python -m ppnn bench`). "
            "Showing the study's numbers only.")
include_study = st.toggle("Include the study's numbers (PPNN 0.47 s, MLP 7.11 s on 1.6 M tracks)",
                          value=True, key="time_include_study", disabled=not by_name)
with panels.user_errors("execution time"):
    view = cached.timing_fig(cached.stamp(by_name[choice]) if choice else None, include_study or not by_name)
    panels.show_view("sec-times", view, page="time", title="Execution time")
    st.dataframe(view.table, hide_index=True)
