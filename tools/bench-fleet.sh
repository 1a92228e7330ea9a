#!/usr/bin/env bash
# Several robots at once against one server with loop closure on: pipeline throughput and lag.
#
# Usage: tools/bench-fleet.sh [--backend disk-vlad|xfeat-vlad] [--robots 4] [--keyframes 36]
#                             [--config FILE.toml] [--out DIR]
#
# Each robot is one session (its own map) streaming TUM fr1_rpy with ground-truth poses, every
# N-th frame (N = 17, 18, 19, … per robot, so the robots send different frames of the sequence)
# up to --keyframes keyframes, all robots at the same time. The script times the streams (until
# the last keyframe is acknowledged) and the pipeline (until every session is idle), then prints
# one line per backend: keyframes, stream seconds, seconds to idle, throughput (keyframes per
# second from the first send to idle), lag after the last acknowledgement, the mean seconds per
# call of the local-feature stage (`loopd_pipeline_stage_duration_seconds{stage="disk"|"xfeat"}`),
# loops accepted, and false loops (`loopd eval loops`: > 0.10 m or > 10° from ground truth).
#
# Binaries from ${CARGO_TARGET_DIR:-target}/release; vocabulary
# ~/.cache/loopd/vocab/<backend>.safetensors (tools/bench-e2e.sh or `loopd vocab build` makes
# it). Needs curl and jq.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${CARGO_TARGET_DIR:-$ROOT/target}/release"
DATA="${LOOPD_SHARED:-$ROOT/../shared}/data/tum_fr1_rpy"
BACKEND=disk-vlad
ROBOTS=4
KEYFRAMES=36
CONFIG=""
OUT="$ROOT/target/fleet"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --backend) BACKEND="$2"; shift 2 ;;
    --robots) ROBOTS="$2"; shift 2 ;;
    --keyframes) KEYFRAMES="$2"; shift 2 ;;
    --config) CONFIG="$(realpath "$2")"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    -h|--help) sed -n '2,19p' "$0"; exit 0 ;;
    *) echo "unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
VOCAB="$HOME/.cache/loopd/vocab/$BACKEND.safetensors"
[[ -f "$VOCAB" ]] || { echo "no vocabulary $VOCAB (loopd vocab build --backend $BACKEND ...)" >&2; exit 1; }
OUT="$OUT/$BACKEND"
rm -rf "$OUT" && mkdir -p "$OUT"
args=(serve --data-dir "$OUT/data" --grpc-addr 127.0.0.1:0 --http-addr 127.0.0.1:0 --backend "$BACKEND" --vocabulary "$VOCAB")
[[ -n "$CONFIG" ]] && args+=(--config "$CONFIG")
LOOPD_LOG="${LOOPD_LOG:-warn}" "$BIN/loopd" "${args[@]}" > "$OUT/server.json" 2> "$OUT/server.log" &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 300); do grep -q listening "$OUT/server.json" 2>/dev/null && break; sleep 0.2; done
grpc=$(jq -r .grpc "$OUT/server.json"); http=$(jq -r .http "$OUT/server.json")
now() { date +%s.%N; }
t0=$(now)
pids=()
for r in $(seq "$ROBOTS"); do
  every=$((16 + r))
  "$BIN/loopd-client" stream --server "http://$grpc" --dataset "$DATA" --poses "$DATA/groundtruth.txt" \
    --every "$every" --limit "$KEYFRAMES" --name "robot$r" --map "robot$r" --quiet \
    > "$OUT/robot$r.log" 2>&1 &
  pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
t_acked=$(now)
ids=$(curl -sf "http://$http/v1/sessions" | jq -r '.sessions[].id')
for id in $ids; do
  until curl -sf "http://$http/v1/sessions/$id/pipeline" | jq -e '.idle' >/dev/null; do sleep 1; done
done
t_idle=$(now)
curl -sf "http://$http/metrics" > "$OUT/metrics.txt"
kf=0; loops=0; false_loops=0
for id in $ids; do
  curl -sf "http://$http/v1/sessions/$id/pipeline" > "$OUT/$id.pipeline.json"
  kf=$((kf + $(jq -r .keyframes "$OUT/$id.pipeline.json")))
  curl -sf "http://$http/v1/sessions/$id/trajectory" > "$OUT/$id.traj.json"
  curl -sf "http://$http/v1/sessions/$id/loops" > "$OUT/$id.loops.json"
  "$BIN/loopd" eval loops --ref "$DATA/groundtruth.txt" --trajectory "$OUT/$id.traj.json" \
    --loops "$OUT/$id.loops.json" --scale 1 --json > "$OUT/$id.loops_eval.json"
  loops=$((loops + $(jq -r .loops_accepted "$OUT/$id.pipeline.json")))
  false_loops=$((false_loops + $(jq -r .false_loops "$OUT/$id.loops_eval.json")))
done
stage=$(awk -v s="${BACKEND%-vlad}" '
  $0 ~ "stage_duration_seconds_sum\\{stage=\"" s "\"" {sum = $2}
  $0 ~ "stage_duration_seconds_count\\{stage=\"" s "\"" {n = $2}
  END {if (n > 0) printf "%.3f s over %d calls", sum / n, n; else print "n/a"}' "$OUT/metrics.txt")
awk -v b="$BACKEND" -v r="$ROBOTS" -v kf="$kf" -v t0="$t0" -v ta="$t_acked" -v ti="$t_idle" \
    -v stage="$stage" -v loops="$loops" -v fl="$false_loops" 'BEGIN {
  printf "| %s | %d robots, %d keyframes | %.1f | %.1f | %.2f | %.1f | %s | %d | %d |\n",
    b, r, kf, ta - t0, ti - t0, kf / (ti - t0), ti - ta, stage, loops, fl }' | tee "$OUT/row.md"
