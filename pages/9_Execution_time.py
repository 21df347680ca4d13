"""Execution time per method (the study's sec:times), from the benchmark results."""

from __future__ import annotations

from pathlib import Path

import streamlit as st

from ppnn.app_support import cached, discovery, panels, shell

ctx = shell.page_setup("time", "Execution time", show=())
files = discovery.list_bench_results()
choice = None
if files:
    names = [str(p.relative_to(discovery.REPO_ROOT)) if p.is_relative_to(discovery.REPO_ROOT) else str(p)
             for p in files]
    choice = st.selectbox("Benchmark result", names, key="time_file")
else:
    st.info("No benchmark result found (run `python -m ppnn bench`; results are JSON under bench/). "
            "Showing the study's numbers only.")
with panels.user_errors("execution time"):
    stamp = cached.stamp(Path(discovery.REPO_ROOT / choice)) if choice else None
    df, fig = cached.timing_fig(stamp)
    panels.show_figure("execution-time", fig, df, page="time", title="Execution time")
    st.dataframe(df, hide_index=True)
