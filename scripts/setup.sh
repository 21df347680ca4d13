#!/usr/bin/env bash
# Create .venv and install the package (editable) with its test extra; idempotent:
# skipped when pyproject.toml and the requirement files are unchanged.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
stamp=.venv/.requirements.sha
want=$(cat pyproject.toml requirements.txt requirements-test.txt | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ] || ! .venv/bin/python -c "import ppnn" 2>/dev/null; then
  .venv/bin/pip install --disable-pip-version-check -q -e ".[test]"
  echo "$want" > "$stamp"
fi
