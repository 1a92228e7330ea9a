#!/usr/bin/env bash
# Runs loopd's whole test suite after installing what it needs (tools/setup.sh). Tests run in the
# release profile: the networks and the odometry are too slow unoptimised.
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/setup.sh
export LOOPD_REQUIRE_GRPCURL=1 LOOPD_REQUIRE_WEIGHTS=1 LOOPD_REQUIRE_BAGS=1 LOOPD_REQUIRE_FFMPEG=1
cargo test --workspace --release "$@"
# The HTTP API against its OpenAPI document (schemathesis from PyPI, every default check), on the
# binary the tests just built; skipped when the tests were filtered by arguments.
if [[ $# -eq 0 ]]; then
  bash tools/schemathesis.sh
  # The Python client (clients/python): pip-installed into a fresh venv, pytest against the
  # loopd binary just built.
  bash tools/python-client.sh "${CARGO_TARGET_DIR:-target}/release/loopd"
  # deploy/: Kubernetes manifests, compose and the systemd unit, validated offline.
  bash tools/check-deploy.sh
fi
