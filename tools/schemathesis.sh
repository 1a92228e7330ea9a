#!/usr/bin/env bash
# schemathesis (PyPI) against a running loopd's HTTP API with an admin token: every default check
# over every operation of /v1/openapi.json (config: ./schemathesis.toml).
#   tools/schemathesis.sh [extra schemathesis args]     e.g. --max-examples 500 --seed 7
# Uses ${CARGO_TARGET_DIR:-target}/release/loopd (build it first) and a venv in
# ~/.cache/loopd/schemathesis-venv. Exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${LOOPD_SCHEMATHESIS_VENV:-$HOME/.cache/loopd/schemathesis-venv}"
if [[ ! -x "$VENV/bin/schemathesis" ]]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "schemathesis==4.32.5"
fi
BIN="${CARGO_TARGET_DIR:-target}/release/loopd"
DIR="$(mktemp -d)"
trap 'kill "$PID" 2>/dev/null || true; rm -rf "$DIR"' EXIT
TOKEN="$("$BIN" token create --role admin --name schemathesis --data-dir "$DIR/data" 2>/dev/null)"
"$BIN" serve --data-dir "$DIR/data" --grpc-addr 127.0.0.1:0 --http-addr 127.0.0.1:0 --backend none \
  >"$DIR/out" 2>"$DIR/log" &
PID=$!
for _ in $(seq 100); do grep -q listening "$DIR/out" 2>/dev/null && break; sleep 0.1; done
HTTP="$(sed -n 's/.*"http":"\([^"]*\)".*/\1/p' "$DIR/out")"
[[ -n "$HTTP" ]] || { cat "$DIR/log" >&2; echo "the server did not start" >&2; exit 1; }
"$VENV/bin/schemathesis" --config-file schemathesis.toml run "http://$HTTP/v1/openapi.json" \
  -H "Authorization: Bearer $TOKEN" --seed "${SCHEMATHESIS_SEED:-29}" "$@"
