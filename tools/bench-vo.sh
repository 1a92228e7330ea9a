#!/usr/bin/env bash
# Odometry accuracy on TUM fr1/rpy (whole sequence, 723 frames): `loopd-client vo` with N seeds
# (default 5: seeds 0..4), ATE after Sim(3) alignment from `loopd eval ate`, and the median.
# DPVO's published median of 5 runs on this sequence is 0.0455 m (DPV-SLAM 0.0294 m).
# Rotation error, which ATE (positions) does not see on this rotation-dominated sequence: the
# relative-rotation RPE over 10 estimated poses (~0.33 s), `loopd eval rpe --pose-relation
# angle_deg --delta 10`, median and RMSE in degrees.
# With evo installed (EVO=path/to/evo_ape), each run is cross-checked with `evo_ape tum -as`.
#
# Usage: tools/bench-vo.sh [--seeds N] [--out DIR] [--no-proximity] [--no-rotation-prior]
#                          [--depth-prior-weight W]
# (the odometry runs with its proximity loop closure, the default; --no-proximity: the odometry
# alone; --no-rotation-prior: the motion model's prediction alone, as before the rotation prior)
# Binaries from ${CARGO_TARGET_DIR:-target}/release. Throughput: `cargo bench -p loopd-client --bench vo_fps`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${CARGO_TARGET_DIR:-$ROOT/target}/release"
DS="${LOOPD_SHARED:-$ROOT/../shared}/data/tum_fr1_rpy"
SEEDS=5
OUT="$ROOT/target/vo"
VO_EXTRA=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --seeds) SEEDS="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --no-rotation-prior) VO_EXTRA+=(--no-rotation-prior); shift ;;
    --no-proximity) VO_EXTRA+=(--no-proximity); shift ;;
    --depth-prior-weight) VO_EXTRA+=(--depth-prior-weight "$2"); shift 2 ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    *) echo "unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
for b in loopd loopd-client; do
  [[ -x "$BIN/$b" ]] || { echo "no $BIN/$b: run cargo build --release --workspace first" >&2; exit 1; }
done
mkdir -p "$OUT"
echo "| seed | ATE rmse (m) | evo rmse (m) | rotation RPE/10 median (deg) | rotation RPE/10 rmse (deg) | wall s |"
echo "|---|---|---|---|---|---|"
ates=()
rots=()
for ((s = 0; s < SEEDS; s++)); do
  est="$OUT/seed$s.tum"
  t0=$(date +%s.%N)
  "$BIN/loopd-client" vo --dataset "$DS" --out "$est" --seed "$s" "${VO_EXTRA[@]}" 2> "$OUT/seed$s.log"
  t1=$(date +%s.%N)
  ate=$("$BIN/loopd" eval ate --ref "$DS/groundtruth.txt" --est "$est" --format tum --align sim3 --json |
    python3 -c 'import json,sys; print("%.6f" % json.load(sys.stdin)["stats"]["rmse"])')
  evo="-"
  if [[ -n "${EVO:-}" ]]; then
    evo=$("$EVO" tum "$DS/groundtruth.txt" "$est" -as 2>/dev/null | awk '$1=="rmse"{printf "%.6f", $2}')
  fi
  read -r rot_median rot_rmse < <("$BIN/loopd" eval rpe --ref "$DS/groundtruth.txt" --est "$est" \
    --pose-relation angle_deg --delta 10 --json |
    python3 -c 'import json,sys; s=json.load(sys.stdin)["stats"]; print("%.3f %.3f" % (s["median"], s["rmse"]))')
  ates+=("$ate")
  rots+=("$rot_median")
  printf '| %d | %s | %s | %s | %s | %s |\n' "$s" "$ate" "$evo" "$rot_median" "$rot_rmse" \
    "$(python3 -c "print(round($t1 - $t0, 1))")"
done
printf '%s\n' "${rots[@]}" | sort -g | awk '{a[NR]=$1} END{m=(NR%2)?a[(NR+1)/2]:(a[NR/2]+a[NR/2+1])/2; printf "median rotation RPE over 10 poses, median of %d runs: %.2f deg\n", NR, m}'
printf '%s\n' "${ates[@]}" | sort -g | awk '{a[NR]=$1} END{m=(NR%2)?a[(NR+1)/2]:(a[NR/2]+a[NR/2+1])/2; printf "median ATE of %d runs: %.4f m (DPVO 0.0455 m, DPV-SLAM 0.0294 m; target <= 0.09 m)\n", NR, m}'
