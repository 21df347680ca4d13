"""Helpers for the Streamlit app (``app.py`` and ``pages/``) that are not analysis.

Two layers:

* Streamlit-free, unit-testable modules: :mod:`~ppnn.app_support.settings`
  (environment knobs), :mod:`~ppnn.app_support.state` (session defaults, cut
  choice), :mod:`~ppnn.app_support.uploads` (size limit, validation, atomic
  never-overwriting saves), :mod:`~ppnn.app_support.discovery` (data sets and
  models on disk), :mod:`~ppnn.app_support.registry` (figures of the session
  for the zip export), :mod:`~ppnn.app_support.sampling` (browser subsampling).
* The thin Streamlit layer the pages share: :mod:`~ppnn.app_support.shell`
  (page set-up and the global sidebar), :mod:`~ppnn.app_support.cached`
  (bounded ``st.cache_data`` / ``st.cache_resource`` wrappers around library
  calls) and :mod:`~ppnn.app_support.panels` (a figure with its export buttons,
  user-facing error display). Only these three import ``streamlit``.

Nothing here computes physics: the pages gather widget values, call library
functions through :mod:`~ppnn.app_support.cached` and show the results.
"""

__all__: list[str] = []
