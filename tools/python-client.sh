#!/usr/bin/env bash
# The Python client's tests (clients/python, pytest) against the loopd binary the Rust tests
# built: installs the package with one pip command into a fresh venv, then runs pytest.
#   usage: tools/python-client.sh [LOOPD_BIN]
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${1:-${CARGO_TARGET_DIR:-target}/release/loopd}"
venv="${LOOPD_PYCLIENT_VENV:-$HOME/.cache/loopd/pyclient-venv}"
rm -rf "$venv"
python3 -m venv "$venv"
"$venv/bin/pip" install --quiet --disable-pip-version-check "./clients/python[test]"
rm -rf clients/python/build clients/python/src/*.egg-info
LOOPD_BIN="$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")" \
  "$venv/bin/python" -m pytest -q clients/python/tests
