#!/usr/bin/env bash
# The main job on a fresh machine: build loopd, start the server with loop closure (disk-vlad
# retrieval, DISK + LightGlue verification, Sim(3) pose graph), run the bundled client's own
# monocular odometry on TUM fr1_rpy streaming its keyframes and applying the corrections, wait
# for the pipeline to finish, and report the trajectory error against the ground truth: the
# odometry alone, with its proximity loop closure (DPV-SLAM's), with the server's loop closure on
# top, and DPV-SLAM's and DPVO's published numbers for the sequence.
# Output lands in ./demo-out/. The first run also builds a disk-vlad vocabulary from Gardens Point
# (another dataset) into ~/.cache/loopd/vocab/ (a few minutes on 2 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/setup.sh
shared="${LOOPD_SHARED:?set LOOPD_SHARED to the folder holding data/tum_fr1_rpy}"
data="$shared/data/tum_fr1_rpy"
cargo build --release -p loopd -p loopd-client
target="${CARGO_TARGET_DIR:-target}/release"
vocab="$HOME/.cache/loopd/vocab/disk-vlad.safetensors"
if [[ ! -f "$vocab" ]]; then
  mkdir -p "$(dirname "$vocab")"
  "$target/loopd" vocab build --backend disk-vlad --every 4 \
    --images "$shared/data/gardens_point_walking/day_right" --out "$vocab"
fi
rm -rf demo-out && mkdir -p demo-out
ate() { "$target/loopd" eval ate --ref "$data/groundtruth.txt" --est "$1" --format tum --align sim3 | awk '/rmse/{print $2}'; }
echo "odometry alone, then with its proximity loop closure (no server)..."
"$target/loopd-client" vo --dataset "$data" --no-proximity --out demo-out/odometry.tum
"$target/loopd-client" vo --dataset "$data" --out demo-out/proximity.tum
"$target/loopd" serve --data-dir demo-out/loopd-data --backend disk-vlad --vocabulary "$vocab" \
  > demo-out/server.json 2> demo-out/server.log &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 100); do grep -q listening demo-out/server.json 2>/dev/null && break; sleep 0.2; done
"$target/loopd-client" run --server http://127.0.0.1:50051 --dataset "$data" --name fr1_rpy-demo \
  --out demo-out/client-trajectory.tum
session=$(curl -sf http://127.0.0.1:8080/v1/sessions | jq -r '.sessions[-1].id')
echo "waiting for the loop-closure pipeline (DISK on the CPU takes seconds per keyframe)..."
until curl -sf "http://127.0.0.1:8080/v1/sessions/$session/pipeline" \
  | jq -e '.idle' > /dev/null; do sleep 5; done
curl -sf "http://127.0.0.1:8080/v1/sessions/$session/pipeline"; echo
curl -sf "http://127.0.0.1:8080/v1/sessions/$session/threshold" | jq -c '{mode, value, history}'
curl -sf "http://127.0.0.1:8080/v1/sessions/$session/loops" | jq -c '.loops[] | {query_keyframe_id, match_keyframe_id, status, inliers, reason}'
curl -sf "http://127.0.0.1:8080/v1/sessions/$session/trajectory?format=tum" > demo-out/keyframes.tum
"$target/loopd" eval ate --ref "$data/groundtruth.txt" --est demo-out/client-trajectory.tum --format tum --align sim3
loops=$(curl -sf "http://127.0.0.1:8080/v1/sessions/$session/pipeline" | jq -r '.loops_accepted')
kill -TERM $server; wait $server || true
trap - EXIT
echo
echo "TUM fr1_rpy, ATE RMSE after Sim(3) alignment (m), every frame:"
printf '  %-58s %s\n' "odometry alone (loopd-client vo --no-proximity)" "$(ate demo-out/odometry.tum)"
printf '  %-58s %s\n' "with proximity loop closure (loopd-client vo)" "$(ate demo-out/proximity.tum)"
printf '  %-58s %s\n' "with server loop closure too (loopd-client run, $loops loops)" "$(ate demo-out/client-trajectory.tum)"
printf '  %-58s %s\n' "server's keyframe trajectory (its pose graph)" "$(ate demo-out/keyframes.tum)"
printf '  %-58s %s\n' "DPVO (published, median of 5 runs)" "0.0455"
printf '  %-58s %s\n' "DPV-SLAM (published, median of 5 runs)" "0.0294"
echo "demo done: trajectories in demo-out/*.tum, server log in demo-out/server.log"
