#!/usr/bin/env bash
# Set up (venv) and launch the Streamlit app on the loopback address.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m streamlit run app.py --server.headless true \
  --server.address 127.0.0.1 --browser.gatherUsageStats false "$@"
