#!/usr/bin/env bash
# The main job on a fresh machine: build loopd, start the server, stream TUM fr1_rpy keyframes
# (ground-truth poses) from the shared data with the bundled client, read the result back over
# HTTP, and stop the server. Output lands in ./demo-out/.
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/setup.sh
data="${LOOPD_SHARED:?set LOOPD_SHARED to the folder holding data/tum_fr1_rpy}/data/tum_fr1_rpy"
cargo build --release -p loopd -p loopd-client
target="${CARGO_TARGET_DIR:-target}/release"
mkdir -p demo-out
"$target/loopd" serve --data-dir demo-out/loopd-data > demo-out/server.json 2> demo-out/server.log &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 50); do grep -q listening demo-out/server.json 2>/dev/null && break; sleep 0.2; done
"$target/loopd-client" stream --server http://127.0.0.1:50051 --dataset "$data" \
  --poses "$data/groundtruth.txt" --every 5 --name fr1_rpy-demo --out demo-out/trajectory.tum
curl -s http://127.0.0.1:8080/v1/sessions | head -c 600; echo
curl -s http://127.0.0.1:8080/metrics | grep -E '^loopd_keyframes_(received|stored)_total'
kill -TERM $server; wait $server || true
trap - EXIT
echo "demo done: trajectory in demo-out/trajectory.tum, server log in demo-out/server.log"
