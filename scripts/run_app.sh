#!/usr/bin/env bash
# Set up (venv) and launch the Streamlit app on the loopback address.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# ppnn.app.launch: warms the server process up (imports, numba kernels), then runs `streamlit run app.py`
exec .venv/bin/python -m ppnn.app.launch --server.headless true \
  --server.address 127.0.0.1 --browser.gatherUsageStats false "$@"
