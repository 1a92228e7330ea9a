#!/usr/bin/env bash
# End-to-end evaluation of loopd on TUM fr1_rpy, one fresh server per backend and mode.
#
# Usage:
#   tools/bench-e2e.sh [--backends "none bovw disk-vlad"] [--out DIR] [--vocab-dir DIR]
#                      [--config FILE.toml] [--dataset DIR] [--wait-secs N] [--quick]
#                      [--modes "run drift depth"] [--depth] [--keep-data] [--client-seed N]
#
# Modes (each backend runs once per mode, against its own `loopd serve` on free ports with a
# fresh temporary data dir):
#   run    `loopd-client run`: the client's own monocular odometry streams keyframes and applies
#          the server's corrections. ATE (Sim(3)-aligned, metres) of the client's per-frame
#          trajectory and of the server's final keyframe trajectory. Loops are judged with the
#          ATE alignment scale as metres per odometry unit.
#   drift  `loopd-client stream --poses groundtruth --every 8 --drift-seed 1`: ground truth
#          corrupted by a seeded drift. ATE before (the drifted poses as sent) and after (the
#          server's final trajectory). Loops are judged with scale 1 (poses are metric, drifted).
#   depth  `loopd-client stream --poses groundtruth --every 2 --limit 85 --depth` with a stronger
#          seeded drift (DEPTH_DRIFT below): the first 170 frames, the part of fr1_rpy that has
#          depth images, so the server lifts keypoints with the sensor depth. Monocular
#          triangulation on this sequence is too weak to verify loops even with ground-truth poses
#          (`examples/verify_recall.rs`: triangulated depth is off by a median 24-80 %); with depth
#          a true revisit gets ~200 RANSAC inliers. ATE before/after as in drift, over these frames.
#   `--client-seed N` seeds the client's odometry in `run` mode (`loopd-client run --seed`,
#          default 0): its patch selection, hence its trajectory and the loops found. One run can
#          gain or lose a borderline loop, so compare builds over several seeds.
#   $CLIENT_ARGS is added to `loopd-client run`'s arguments (e.g. CLIENT_ARGS=--no-proximity for
#          the odometry without its proximity loop closure).
#   `--keep-data` keeps each server's data directory (its SQLite database, for
#          `tools/threshold-audit.py`) instead of deleting it; the log names the folder.
#   `--modes "run drift depth"` picks modes (default all three); `--quick` is `--modes "drift
#          depth"`. `--depth` also sends TUM's depth images in the drift mode.
#
# Per run the script waits until `GET /v1/sessions/{id}/pipeline` is idle (the server queues a
# keyframe's work before acknowledging it, so once the stream has ended, idle means every
# queryable keyframe was queried, whatever `query_delay` is), then fetches
# the trajectory (TUM and JSON), the loops, the pipeline counters and /metrics, computes
# `loopd eval ate --align sim3`, `loopd eval loops` (false loops: > 0.10 m or > 10° from the
# ground-truth relative pose) and the mean seconds per pipeline stage
# (`loopd_pipeline_stage_duration_seconds_sum / _count`), and plots the trajectory with
# `loopd eval plot`. Everything lands in OUT/<mode>/<backend>/; the summary is OUT/report.md
# (default OUT = target/e2e).
#
# Backends: `none bovw disk-vlad` by default (`xfeat-vlad` on request: XFeat + LighterGlue); `anyloc` is added when $LOOPD_DINOV2_WEIGHTS names a
# file and VOCAB_DIR/anyloc.safetensors exists. Vocabularies are read from VOCAB_DIR (default
# ~/.cache/loopd/vocab: disk-vlad.safetensors, bovw.bin); missing ones are built from
# /work/shared/data/gardens_point_walking/day_right (another dataset: nothing is trained on the
# test sequence). disk-vlad's vocabulary uses the `[pipeline.disk] max_side` of --config when it sets one.
#
# Binaries: ${CARGO_TARGET_DIR:-target}/release/{loopd,loopd-client} (build them first:
# `cargo build --release -p loopd -p loopd-client`). Needs curl and jq.
#
# Reference numbers (fr1_rpy, ATE RMSE, Sim(3)-aligned): DPV-SLAM 0.0294 m, DPVO 0.0455 m.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${CARGO_TARGET_DIR:-$ROOT/target}/release"
LOOPD="$BIN/loopd"
CLIENT="$BIN/loopd-client"

BACKENDS="none bovw disk-vlad"
BACKENDS_SET=0
OUT="$ROOT/target/e2e"
VOCAB_DIR="$HOME/.cache/loopd/vocab"
CONFIG=""
DATASET="${LOOPD_SHARED:-$ROOT/../shared}/data/tum_fr1_rpy"
VOCAB_IMAGES="${LOOPD_SHARED:-$ROOT/../shared}/data/gardens_point_walking/day_right"
WAIT_SECS=3600
QUICK=0
DEPTH=0
MODES_ARG=""
KEEP_DATA=0
CLIENT_SEED=0
# The depth mode's drift (override with DEPTH_DRIFT_ARGS): over its 0.43 m and 5.8 rad of travel
# the stream defaults (2 deg/rad, 3 %, 0.05/m) move the trajectory by millimetres; these give
# ~1 cm of ATE. A drift 3x stronger (3 deg/rad, 30 %, 0.5/m: 2.5 cm) is beyond the odometry noise
# model of [pipeline.optimisation], and the χ² gate then rejects the true loop as an outlier.
DEPTH_DRIFT=(${DEPTH_DRIFT_ARGS:---drift-seed 1 --drift-rot-deg-per-rad 1 --drift-trans 0.1 --drift-scale-per-m 0.2})

die() { echo "bench-e2e: $*" >&2; exit 1; }
log() { echo "[$(date -u +%H:%M:%S)] $*" >&2; }

while [[ $# -gt 0 ]]; do
  case "$1" in
    --backends) BACKENDS="$2"; BACKENDS_SET=1; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --vocab-dir) VOCAB_DIR="$2"; shift 2 ;;
    --config) CONFIG="$(realpath "$2")"; shift 2 ;;
    --dataset) DATASET="$2"; shift 2 ;;
    --wait-secs) WAIT_SECS="$2"; shift 2 ;;
    --quick) QUICK=1; shift ;;
    --modes) MODES_ARG="$2"; shift 2 ;;
    --keep-data) KEEP_DATA=1; shift ;;
    --client-seed) CLIENT_SEED="$2"; shift 2 ;;
    --depth) DEPTH=1; shift ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) die "unknown argument: $1 (see --help)" ;;
  esac
done

for b in "$LOOPD" "$CLIENT"; do [[ -x "$b" ]] || die "missing binary $b"; done
command -v jq >/dev/null || die "jq is required"
command -v curl >/dev/null || die "curl is required"
GT="$DATASET/groundtruth.txt"
[[ -f "$GT" ]] || die "no ground truth at $GT"
[[ -z "$CONFIG" || -f "$CONFIG" ]] || die "no config file $CONFIG"
if [[ "$BACKENDS_SET" == 0 && -n "${LOOPD_DINOV2_WEIGHTS:-}" && -f "${LOOPD_DINOV2_WEIGHTS:-}" \
      && -f "$VOCAB_DIR/anyloc.safetensors" ]]; then
  BACKENDS="$BACKENDS anyloc"
fi
MODES="run drift depth"
[[ "$QUICK" == 1 ]] && MODES="drift depth"
[[ -n "$MODES_ARG" ]] && MODES="$MODES_ARG"
for m in $MODES; do [[ "$m" =~ ^(run|drift|depth)$ ]] || die "unknown mode $m (run, drift, depth)"; done
mkdir -p "$OUT"
OUT="$(realpath "$OUT")"

SERVER_PID=""
TMP_ROOT="$(mktemp -d -t loopd-e2e.XXXXXX)"
cleanup() {
  if [[ -n "$SERVER_PID" ]] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill "$SERVER_PID" 2>/dev/null || true
    wait "$SERVER_PID" 2>/dev/null || true
  fi
  if [[ "$KEEP_DATA" == 1 ]]; then
    log "server data directories kept under $TMP_ROOT (tools/threshold-audit.py reads them)"
  else
    rm -rf "$TMP_ROOT"
  fi
}
trap cleanup EXIT

# --- vocabularies -------------------------------------------------------------------------------
vocab_file() {
  case "$1" in
    none) echo "" ;;
    bovw) echo "$VOCAB_DIR/bovw.bin" ;;
    disk-vlad) echo "$VOCAB_DIR/disk-vlad.safetensors" ;;
    xfeat-vlad) echo "$VOCAB_DIR/xfeat-vlad.safetensors" ;;
    anyloc) echo "$VOCAB_DIR/anyloc.safetensors" ;;
    *) die "unknown backend $1" ;;
  esac
}

ensure_vocab() {
  local backend="$1" f
  f="$(vocab_file "$backend")"
  [[ -z "$f" || -f "$f" ]] && return 0
  mkdir -p "$VOCAB_DIR"
  [[ -d "$VOCAB_IMAGES" ]] || die "no vocabulary images at $VOCAB_IMAGES"
  case "$backend" in
    bovw)
      log "building bovw vocabulary from $VOCAB_IMAGES (every 2nd image) -> $f"
      "$LOOPD" vocab build --kind bovw --images "$VOCAB_IMAGES" --every 2 --out "$f" ;;
    disk-vlad|xfeat-vlad)
      local side_args=() side="" section="${backend%-vlad}"
      if [[ -n "$CONFIG" ]]; then
        # `max_side` of [pipeline.disk] (or [pipeline.xfeat]).
        side="$(sed -n "/^\\[pipeline\\.$section\\]/,/^\\[/s/^[[:space:]]*max_side[[:space:]]*=[[:space:]]*\\([0-9]\\+\\).*/\\1/p" \
          "$CONFIG" | head -n1)"
      fi
      [[ -n "$side" ]] && side_args=(--disk-max-side "$side")
      log "building $backend vocabulary from $VOCAB_IMAGES (every 4th image${side:+, max_side $side}) -> $f"
      "$LOOPD" vocab build --backend "$backend" --images "$VOCAB_IMAGES" --every 4 \
        "${side_args[@]}" --out "$f" ;;
    anyloc) die "anyloc needs $f (not built by this script)" ;;
  esac
}

# --- server -------------------------------------------------------------------------------------
GRPC=""; HTTP=""
start_server() {
  local backend="$1" dir="$2" data vocab args=()
  data="$(mktemp -d -p "$TMP_ROOT" data.XXXXXX)"
  vocab="$(vocab_file "$backend")"
  args=(serve --data-dir "$data" --grpc-addr 127.0.0.1:0 --http-addr 127.0.0.1:0 --backend "$backend")
  [[ -n "$vocab" ]] && args+=(--vocabulary "$vocab")
  [[ -n "$CONFIG" ]] && args+=(--config "$CONFIG")
  [[ "$backend" == anyloc ]] && args+=(--dinov2-weights "$LOOPD_DINOV2_WEIGHTS")
  "$LOOPD" "${args[@]}" >"$dir/server.stdout" 2>"$dir/server.log" &
  SERVER_PID=$!
  local line="" t=0
  while [[ -z "$line" ]]; do
    kill -0 "$SERVER_PID" 2>/dev/null || { tail -n 20 "$dir/server.log" >&2; die "server exited"; }
    (( t++ > 600 )) && die "server did not report listening within 60 s"
    sleep 0.1
    line="$(grep -m1 '"event":"listening"' "$dir/server.stdout" || true)"
  done
  GRPC="$(jq -r .grpc <<<"$line")"
  HTTP="$(jq -r .http <<<"$line")"
  log "server ($backend) pid $SERVER_PID grpc $GRPC http $HTTP"
}

stop_server() {
  [[ -n "$SERVER_PID" ]] || return 0
  kill "$SERVER_PID" 2>/dev/null || true
  wait "$SERVER_PID" 2>/dev/null || true
  SERVER_PID=""
}

api() { curl -fsS --max-time 60 "http://$HTTP$1"; }

session_id() {
  api /v1/sessions | jq -r --arg n "$1" '[.sessions[] | select(.name == $n)][0].id // empty'
}

# Polls the pipeline until idle (called after the stream's last acknowledgement); writes
# pipeline.json.
wait_pipeline() {
  local sid="$1" dir="$2" start=$SECONDS p
  while true; do
    p="$(api "/v1/sessions/$sid/pipeline")"
    if jq -e '.idle' >/dev/null <<<"$p"; then
      break
    fi
    (( SECONDS - start > WAIT_SECS )) && { log "pipeline not done after $WAIT_SECS s: $p"; break; }
    sleep 2
  done
  # One more look after a pause: an optimisation may be finishing its revision.
  sleep 1
  api "/v1/sessions/$sid/pipeline" >"$dir/pipeline.json"
  log "pipeline: $(jq -c . "$dir/pipeline.json")"
}

fetch_results() {
  local sid="$1" dir="$2"
  api "/v1/sessions/$sid/trajectory?format=tum" >"$dir/traj.tum"
  api "/v1/sessions/$sid/trajectory" >"$dir/traj.json"
  api "/v1/sessions/$sid/loops" >"$dir/loops.json"
  api "/v1/sessions/$sid/threshold" >"$dir/threshold.json" || true
  api /metrics >"$dir/metrics.txt"
}

# Mean seconds per stage as a JSON object {stage: {"sum":..,"count":..,"mean":..}}.
stage_times() {
  awk '
    /^loopd_pipeline_stage_duration_seconds_(sum|count)\{/ {
      kind = ($1 ~ /_sum\{/) ? "sum" : "count"
      if (match($1, /stage="[^"]*"/)) {
        st = substr($1, RSTART + 7, RLENGTH - 8)
        v[st, kind] = $2; seen[st] = 1
      }
    }
    END {
      printf "{"; n = 0
      for (s in seen) {
        c = v[s, "count"] + 0; m = (c > 0) ? v[s, "sum"] / c : 0
        printf "%s\"%s\":{\"sum\":%.6f,\"count\":%d,\"mean\":%.6f}", (n++ ? "," : ""), s, v[s, "sum"], c, m
      }
      printf "}\n"
    }' "$1"
}

ate() { # ate REF EST OUT.json
  "$LOOPD" eval ate --ref "$1" --est "$2" --format tum --align sim3 --json >"$3"
}

plot() { # plot EST OUT.png TITLE
  "$LOOPD" eval plot --ref "$GT" --est "$1" --format tum --align sim3 --output "$2" --title "$3" \
    2>>"$(dirname "$2")/plot.log" || log "plot of $1 failed (see plot.log)"
}

# --- one run ------------------------------------------------------------------------------------
run_one() {
  local mode="$1" backend="$2" dir="$OUT/$mode/$backend" name sid t0 wall
  rm -rf "$dir"; mkdir -p "$dir"
  name="e2e-$mode-$backend"
  start_server "$backend" "$dir"
  t0=$SECONDS
  if [[ "$mode" == run ]]; then
    log "$mode/$backend: loopd-client run"
    "$CLIENT" run --server "http://$GRPC" --dataset "$DATASET" --name "$name" \
      --seed "$CLIENT_SEED" ${CLIENT_ARGS:-} --out "$dir/traj_client.txt" --quiet >"$dir/client.log" 2>&1 \
      || { tail -n 20 "$dir/client.log" >&2; die "client failed ($mode/$backend)"; }
  elif [[ "$mode" == depth ]]; then
    log "$mode/$backend: loopd-client stream (every 2, first 85, depth, ${DEPTH_DRIFT[*]})"
    "$CLIENT" stream --server "http://$GRPC" --dataset "$DATASET" --poses "$GT" --every 2 \
      --limit 85 --depth "${DEPTH_DRIFT[@]}" --write-drifted "$dir/drifted.txt" --name "$name" \
      --quiet >"$dir/client.log" 2>&1 \
      || { tail -n 20 "$dir/client.log" >&2; die "client failed ($mode/$backend)"; }
  else
    log "$mode/$backend: loopd-client stream (every 8, drift seed 1)"
    "$CLIENT" stream --server "http://$GRPC" --dataset "$DATASET" --poses "$GT" --every 8 \
      --drift-seed 1 --write-drifted "$dir/drifted.txt" --name "$name" --quiet $([[ $DEPTH == 1 ]] && echo --depth) \
      >"$dir/client.log" 2>&1 \
      || { tail -n 20 "$dir/client.log" >&2; die "client failed ($mode/$backend)"; }
  fi
  sid="$(session_id "$name")"
  [[ -n "$sid" ]] || die "no session named $name"
  wait_pipeline "$sid" "$dir"
  wall=$(( SECONDS - t0 ))
  fetch_results "$sid" "$dir"
  stop_server

  ate "$GT" "$dir/traj.tum" "$dir/ate.json"
  local scale=1 before="null" client="null"
  if [[ "$mode" == run ]]; then
    ate "$GT" "$dir/traj_client.txt" "$dir/ate_client.json"
    client="$(jq .stats.rmse "$dir/ate_client.json")"
    scale="$(jq .alignment_scale "$dir/ate.json")"
    plot "$dir/traj_client.txt" "$dir/plot_client.png" "$mode/$backend: client per-frame trajectory (Sim(3)-aligned)"
  else
    ate "$GT" "$dir/drifted.txt" "$dir/ate_before.json"
    before="$(jq .stats.rmse "$dir/ate_before.json")"
    plot "$dir/drifted.txt" "$dir/plot_before.png" "$mode/$backend: drifted poses as sent (Sim(3)-aligned)"
  fi
  plot "$dir/traj.tum" "$dir/plot.png" "$mode/$backend: server's final keyframe trajectory (Sim(3)-aligned)"
  "$LOOPD" eval loops --ref "$GT" --trajectory "$dir/traj.json" --loops "$dir/loops.json" \
    --scale "$scale" --json >"$dir/loops_eval.json"
  "$LOOPD" eval loops --ref "$GT" --trajectory "$dir/traj.json" --loops "$dir/loops.json" \
    --scale "$scale" >"$dir/loops_eval.txt"

  jq -n \
    --arg mode "$mode" --arg backend "$backend" --argjson wall "$wall" \
    --argjson before "$before" --argjson client "$client" --argjson loop_scale "$scale" \
    --slurpfile pipe "$dir/pipeline.json" --slurpfile ate "$dir/ate.json" \
    --slurpfile loops "$dir/loops_eval.json" --argjson stages "$(stage_times "$dir/metrics.txt")" \
    '{mode: $mode, backend: $backend, wall_s: $wall,
      keyframes: $pipe[0].keyframes, verifications: $pipe[0].verifications,
      loops_accepted: $pipe[0].loops_accepted, revision: $pipe[0].revision,
      ate_m: $ate[0].stats.rmse, ate_scale: $ate[0].alignment_scale,
      ate_before_m: $before, ate_client_m: $client, loop_scale: $loop_scale,
      loops_judged: ($loops[0].loops | length), true_loops: $loops[0].true_loops,
      false_loops: $loops[0].false_loops, false_accepted: $loops[0].false_accepted,
      unmatched: $loops[0].unmatched, stages: $stages}' >"$dir/result.json"
  log "$mode/$backend: $(jq -c '{keyframes, ate_m, ate_before_m, ate_client_m, loops_accepted, false_loops}' "$dir/result.json")"
}

# --- report -------------------------------------------------------------------------------------
fmt_m() {
  local v
  v="$(jq -r 'if . == null then "" else . end' <<<"$1")"
  if [[ -z "$v" ]]; then echo "–"; else printf '%.4f\n' "$v"; fi
}

write_report() {
  local r="$OUT/report.md" mode backend res
  {
    echo "# loopd end-to-end evaluation: $(basename "$DATASET")"
    echo
    echo "Generated $(date -u +%Y-%m-%dT%H:%M:%SZ) by \`tools/bench-e2e.sh\` on $(hostname)" \
      "($(nproc) CPUs), loopd $(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo '?')" \
      "$(git -C "$ROOT" diff --quiet 2>/dev/null || echo '(dirty tree)')."
    echo "Config: ${CONFIG:-defaults}. Vocabularies: \`$VOCAB_DIR\`."
    echo
    echo "ATE: RMSE of translation (m) after Sim(3) alignment (\`loopd eval ate --align sim3\`)."
    echo "False loops: judged loops (status not \`rejected\`) more than 0.10 m or 10° from the"
    echo "ground-truth relative pose (\`loopd eval loops\`). Stage times: mean seconds per call"
    echo "(\`loopd_pipeline_stage_duration_seconds\` sum/count), calls in parentheses; wall: stream"
    echo "start to pipeline idle."
    echo
    echo "Reference (fr1_rpy, ATE RMSE): **DPV-SLAM 0.0294 m**, **DPVO 0.0455 m**."
    for mode in $MODES; do
      echo
      if [[ "$mode" == run ]]; then
        echo "## Mode \`run\`: loopd-client's own monocular odometry (seed $CLIENT_SEED)"
        echo
        echo "ATE (client): the client's per-frame trajectory with the corrections it applied;"
        echo "ATE (server): the server's final keyframe trajectory. Loops judged with the server"
        echo "ATE's alignment scale (m per odometry unit)."
        echo
        echo "| backend | keyframes | ATE client (m) | ATE server (m) | loops accepted | false loops (accepted) | true loops | verifications | seconds per stage | wall (s) |"
        echo "|---|---|---|---|---|---|---|---|---|---|"
      elif [[ "$mode" == depth ]]; then
        echo "## Mode \`depth\`: ground truth of frames 0-169 (the part with depth images), every 2nd, seeded drift, sensor depth sent"
        echo
        echo "Drift: \`${DEPTH_DRIFT[*]}\`. The server lifts keypoints with the depth images."
        echo "ATE before: the drifted poses as sent; after: the server's final trajectory (both over"
        echo "these 85 keyframes)."
        echo
        echo "| backend | keyframes | ATE before (m) | ATE after (m) | loops accepted | false loops (accepted) | true loops | verifications | seconds per stage | wall (s) |"
        echo "|---|---|---|---|---|---|---|---|---|---|"
      else
        echo "## Mode \`drift\`: ground truth every 8th frame with seeded drift (seed 1)"
        echo
        echo "ATE before: the drifted poses as sent; after: the server's final trajectory."
        echo
        echo "| backend | keyframes | ATE before (m) | ATE after (m) | loops accepted | false loops (accepted) | true loops | verifications | seconds per stage | wall (s) |"
        echo "|---|---|---|---|---|---|---|---|---|---|"
      fi
      for backend in $BACKENDS; do
        res="$OUT/$mode/$backend/result.json"
        [[ -f "$res" ]] || { echo "| $backend | failed | | | | | | | | |"; continue; }
        local first second stages
        if [[ "$mode" == run ]]; then
          first="$(fmt_m "$(jq .ate_client_m "$res")")"
        else
          first="$(fmt_m "$(jq .ate_before_m "$res")")"
        fi
        second="$(fmt_m "$(jq .ate_m "$res")")"
        stages="$(jq -r '.stages | to_entries | sort_by(.key)
          | map("\(.key) \(if .value.mean < 0.0001 then "<0.0001" else (.value.mean * 10000 | round / 10000 | tostring) end) (\(.value.count))")
          | join(", ")
          | if . == "" then "–" else . end' "$res")"
        jq -r --arg first "$first" --arg second "$second" --arg stages "$stages" \
          '"| \(.backend) | \(.keyframes) | \($first) | \($second) | \(.loops_accepted) | \(.false_loops) (\(.false_accepted)) | \(.true_loops) | \(.verifications) | \($stages) | \(.wall_s) |"' "$res"
      done
      echo
      echo "Trajectories (\`loopd eval plot --align sim3\`; black: ground truth, red: estimate;"
      echo "top left: top view x-y, then x, y, z against time):"
      echo
      for backend in $BACKENDS; do
        for p in plot_client plot_before plot; do
          [[ -f "$OUT/$mode/$backend/$p.png" ]] || continue
          case "$p" in
            plot_client) what="client" ;; plot_before) what="before (drifted input)" ;;
            *) what="server final" ;;
          esac
          echo "![$mode $backend $what]($mode/$backend/$p.png)"
        done
      done
    done
    echo
    echo "Per-run files (server and client logs, trajectories, loops, metrics, \`loops_eval.txt\`):"
    echo "\`$OUT/<mode>/<backend>/\`."
  } >"$r"
  log "report: $r"
}

for backend in $BACKENDS; do ensure_vocab "$backend"; done
for mode in $MODES; do
  for backend in $BACKENDS; do
    run_one "$mode" "$backend"
    write_report # after every run, so a later failure keeps the finished rows
  done
done
