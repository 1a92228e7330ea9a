#!/usr/bin/env bash
# Multi-session evaluation on Gardens Point Walking: `day_left` and `night_right` streamed as two
# sessions of one map; reports the inter-session loops loopd finds and their precision against the
# dataset's ground truth (a night_right frame k matches day_left frames within ±2, file
# ground_truth_vprbench.csv).
#
# Usage: tools/bench-multisession.sh [--backend disk-vlad|bovw|anyloc] [--vocabulary FILE]
#                                    [--config FILE.toml] [--every N] [--out DIR] [--poses-step M]
# (--every N streams every N-th frame of each traversal; default 4, i.e. 50 + 50 keyframes.)
#
# Poses along the path are not known: every keyframe is sent with the identity pose (only the frame
# order is known). No keypoint can then be triangulated (zero baseline), so no Sim(3) is
# ever estimated; a candidate is verified by the two-view place check instead
# (`[pipeline.verification] two_view_min_inliers`: LightGlue on all keypoints, RANSAC fundamental
# matrix) and recorded with status `place`: the same place, with no metric transform, so it does
# not align the sessions and ATE is not computed. Intrinsics are unknown too: fx = fy = 0.87·width
# (a 60° horizontal field of view), principal point at the centre (the fundamental matrix does not
# use them). `--poses-step M` sends a constant M-metre forward step per frame instead (the
# weakest motion prior with a baseline; triangulation with such fake poses fails anyway).
#
# Binaries from ${CARGO_TARGET_DIR:-target}/release; needs curl and jq. Vocabulary default:
# ~/.cache/loopd/vocab/<backend>.{safetensors,bin} (note: the bench's default disk-vlad and bovw
# vocabularies were built from day_right, another traversal of the same campus).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${CARGO_TARGET_DIR:-$ROOT/target}/release"
GP="${LOOPD_SHARED:-$ROOT/../shared}/data/gardens_point_walking"
BACKEND=disk-vlad
VOCAB=""
CONFIG=""
OUT="$ROOT/target/multisession"
EVERY=4
STEP=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --backend) BACKEND="$2"; shift 2 ;;
    --vocabulary) VOCAB="$2"; shift 2 ;;
    --config) CONFIG="$(realpath "$2")"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --every) EVERY="$2"; shift 2 ;;
    --poses-step) STEP="$2"; shift 2 ;;
    -h|--help) sed -n '2,23p' "$0"; exit 0 ;;
    *) echo "unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
if [[ -z "$VOCAB" ]]; then
  case "$BACKEND" in bovw) VOCAB="$HOME/.cache/loopd/vocab/bovw.bin" ;; *) VOCAB="$HOME/.cache/loopd/vocab/$BACKEND.safetensors" ;; esac
fi
[[ -f "$VOCAB" ]] || { echo "no vocabulary $VOCAB (see README: loopd vocab build)" >&2; exit 1; }
rm -rf "$OUT" && mkdir -p "$OUT"
for s in day_left night_right; do
  d="$OUT/$s"; mkdir -p "$d"
  ln -s "$GP/$s"/*.jpg "$d/"
  read -r w h < <(python3 -c "import struct,sys;f=open(sys.argv[1],'rb').read();i=2
while i<len(f):
  m=f[i+1];l=struct.unpack('>H',f[i+2:i+4])[0]
  if m in (0xC0,0xC2): print(struct.unpack('>H',f[i+7:i+9])[0],struct.unpack('>H',f[i+5:i+7])[0]);break
  i+=2+l" "$d/Image000.jpg")
  awk -v w="$w" -v h="$h" 'BEGIN{printf "%.3f %.3f %.3f %.3f\n", 0.87*w, 0.87*w, (w-1)/2, (h-1)/2}' > "$OUT/$s.calib"
  # Timestamps of a folder dataset are frame indices; identity poses (or STEP m forward per frame).
  awk -v step="$STEP" 'BEGIN{for(i=0;i<200;i++) printf "%d 0 0 %g 0 0 0 1\n", i, step*i}' > "$OUT/$s.poses.tum"
done
args=(serve --data-dir "$OUT/data" --grpc-addr 127.0.0.1:0 --http-addr 127.0.0.1:0 --backend "$BACKEND" --vocabulary "$VOCAB")
[[ -n "$CONFIG" ]] && args+=(--config "$CONFIG")
"$BIN/loopd" "${args[@]}" > "$OUT/server.json" 2> "$OUT/server.log" &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 300); do grep -q listening "$OUT/server.json" 2>/dev/null && break; sleep 0.2; done
grpc=$(jq -r .grpc "$OUT/server.json"); http=$(jq -r .http "$OUT/server.json")
t0=$(date +%s)
for s in day_left night_right; do
  "$BIN/loopd-client" stream --server "http://$grpc" --dataset "$OUT/$s" --calib "$OUT/$s.calib" \
    --poses "$OUT/$s.poses.tum" --max-pose-dt 0.1 --every "$EVERY" --name "$s" --map gardens-point --quiet
done
for id in $(curl -sf "http://$http/v1/sessions?map=gardens-point" | jq -r '.sessions[].id'); do
  until curl -sf "http://$http/v1/sessions/$id/pipeline" | jq -e '.idle' >/dev/null; do sleep 5; done
done
secs=$(( $(date +%s) - t0 ))
night=$(curl -sf "http://$http/v1/sessions?map=gardens-point" | jq -r '.sessions[] | select(.name=="night_right") | .id')
day=$(curl -sf "http://$http/v1/sessions?map=gardens-point" | jq -r '.sessions[] | select(.name=="day_left") | .id')
curl -sf "http://$http/v1/sessions/$night/loops" > "$OUT/loops.json"
curl -sf "http://$http/v1/maps/gardens-point" > "$OUT/map.json"
curl -sf "http://$http/v1/sessions/$night/threshold" > "$OUT/threshold.json"
curl -sf "http://$http/metrics" > "$OUT/metrics.txt"
# Precision of the inter-session loops (query = night_right frame, match = day_left frame).
jq -r --arg day "$day" '.loops[] | select(.match_session_id == $day) | "\(.query_keyframe_id) \(.match_keyframe_id) \(.status) \(.inliers) \(.similarity)"' "$OUT/loops.json" > "$OUT/inter.txt"
awk -F, '/^[0-9]/ {print $1" "$2}' "$GP/ground_truth_vprbench.csv" > "$OUT/gt.txt"
# TRUE: within the ground truth's ±2 frames; NEAR: not, but within one keyframe (±EVERY frames).
awk -v every="$EVERY" 'NR==FNR {gt[$1]=" "substr($0, index($0," ")+1)" "; next}
     { ok = index(gt[$1], " "$2" ") > 0; d = $1 - $2; if (d < 0) d = -d; near = !ok && d <= every;
       st=$3; n[st]++; if (ok) t[st]++; if (near) a[st]++;
       printf "%s night %d -> day %d: %s (inliers %d, similarity %.3f)\n", (ok?"TRUE ":(near?"NEAR ":"FALSE")), $1, $2, st, $4, $5 }
     END { for (s in n) printf "%s: %d loops, %d true (precision %.2f), %d more within one keyframe (precision %.2f)\n", s, n[s], t[s], t[s]/n[s], a[s], (t[s]+a[s])/n[s] }' \
  "$OUT/gt.txt" "$OUT/inter.txt" | tee "$OUT/summary.txt"
jq -c '{inter_session_loops, sessions: [.sessions[] | {name, aligned, reference_session_id}]}' "$OUT/map.json" | tee -a "$OUT/summary.txt"
echo "wall time ${secs} s; outputs in $OUT" | tee -a "$OUT/summary.txt"
kill -TERM $server; wait $server || true
trap - EXIT
