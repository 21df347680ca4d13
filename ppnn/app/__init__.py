"""Helpers for the Streamlit app (``app.py`` and ``pages/``) that are not analysis.

Two layers:

* Streamlit-free, unit-testable modules: :mod:`~ppnn.app.settings`
  (environment knobs), :mod:`~ppnn.app.state` (session defaults, cut
  choice), :mod:`~ppnn.app.uploads` (size limit, validation, atomic
  never-overwriting saves), :mod:`~ppnn.app.discovery` (data sets and
  models on disk), :mod:`~ppnn.app.figure_basket` (figures of the session
  for the zip export).
* The thin Streamlit layer the pages share: :mod:`~ppnn.app.shell`
  (page set-up and the global sidebar), :mod:`~ppnn.app.cached`
  (bounded ``st.cache_data`` / ``st.cache_resource`` wrappers around library
  calls) and :mod:`~ppnn.app.panels` (a figure with its export buttons,
  user-facing error display). Only these three import ``streamlit``.

Nothing here computes physics: the pages gather widget values, call library
functions through :mod:`~ppnn.app.cached` and show the results.
"""

__all__: list[str] = []
