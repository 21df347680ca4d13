#!/usr/bin/env bash
# Create .venv and install the package (editable) with its test extra; idempotent:
# skipped when pyproject.toml and the requirement files are unchanged.
# Also installs Debian's chromium (browser tests, figure export) when it is missing and
# apt is available, as .ci/run does; otherwise says in one line what to install.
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
if [ ! -x /usr/bin/chromium ]; then
  sudo=""
  if [ "$(id -u)" != 0 ] && command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then sudo="sudo"; fi
  if command -v apt-get >/dev/null 2>&1 && { [ "$(id -u)" = 0 ] || [ -n "$sudo" ]; }; then
    echo "setup: installing Debian chromium (browser tests, figure export) ..."
    $sudo env DEBIAN_FRONTEND=noninteractive apt-get update -qq
    $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "setup: /usr/bin/chromium is missing: install Debian's chromium package (apt-get install chromium) or the browser tests are skipped and the report writes no images" >&2
  fi
fi
