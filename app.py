"""PPNN Studio: the entry point of the Streamlit app (``streamlit run app.py``).

It declares the navigation (``ppnn.app.shell.navigation``: sections Start,
Figures, PPNN from ``ppnn.app.state.PAGE_TABLE``) and runs the picked page. Every
page in ``pages/`` starts with ``ppnn.app.shell.page_setup``, which initialises
the session state and draws the global sidebar; a page that Streamlit runs
directly declares the same navigation there, so the sidebar is the same however
a page is reached. Pages only gather widget values, call cached library
functions and show results.
"""

from __future__ import annotations

from ppnn.app import shell

page = shell.navigation()
with shell.serving_pages():
    page.run()
