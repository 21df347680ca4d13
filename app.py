"""PPNN Studio: the entry point of the Streamlit app (``streamlit run app.py``).

It only declares the navigation. Every page in ``pages/`` is self-contained: it
starts with ``ppnn.app.shell.page_setup``, which initialises the session
state (``ppnn.app.state.SESSION_DEFAULTS``) and draws the global sidebar,
so a page also works when Streamlit runs it directly (``AppTest.switch_page``, or
a first request to a page URL, which Streamlit serves from the ``pages/`` folder).
Pages only gather widget values, call cached library functions and show results.
"""

from __future__ import annotations

import streamlit as st

from ppnn.app.state import PAGE_TABLE

navigation = st.navigation(
    {
        section: [st.Page(f"pages/{file}", title=title, icon=icon, default=(file == PAGE_TABLE[0][0]))
                  for file, title, icon, sec in PAGE_TABLE if sec == section]
        for section in dict.fromkeys(sec for *_, sec in PAGE_TABLE)
    }
)
navigation.run()
