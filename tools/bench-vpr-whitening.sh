#!/usr/bin/env bash
# PCA-whitening of disk-vlad descriptors on Gardens Point Walking: recall@1/5/10 of the raw
# 4096-D descriptors and of whitenings to d dimensions, side by side in one run, with the bytes
# each descriptor takes in the index.
#
# day_left is the database. Each query traversal (night_right, day_right) gets a vocabulary and
# whitenings fitted on the third traversal (day_right, night_right), so neither the database nor
# the queries trained them (README "Place recognition on Gardens Point").
#
# Usage: tools/bench-vpr-whitening.sh [--dims 32,64,128,192] [--regularizers 0.001,0.1,1]
#                                     [--disk-max-side 320] [--out DIR]
# Binaries from ${CARGO_TARGET_DIR:-target}/release (cargo build --release -p loopd).
set -eEuo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
LOOPD="${CARGO_TARGET_DIR:-$ROOT/target}/release/loopd"
GP="${LOOPD_SHARED:-$ROOT/../shared}/data/gardens_point_walking"
DIMS=32,64,128,192
REGS=0.001,0.1,1
SIDE=320
OUT="$ROOT/target/vpr-whitening"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --dims) DIMS="$2"; shift 2 ;;
    --regularizers) REGS="$2"; shift 2 ;;
    --disk-max-side) SIDE="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    *) echo "unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
  esac
done
[[ -x "$LOOPD" ]] || { echo "no $LOOPD: run cargo build --release -p loopd" >&2; exit 1; }
[[ -d "$GP/day_left" ]] || { echo "no Gardens Point data at $GP (set LOOPD_SHARED)" >&2; exit 1; }
mkdir -p "$OUT"
export LOOPD_LOG="${LOOPD_LOG:-warn}" RUST_BACKTRACE=0
# Progress bars and logs go to stderr.log; on a failure its end is shown.
: > "$OUT/stderr.log"
trap 'echo "failed; the end of $OUT/stderr.log:" >&2; tail -c 2000 "$OUT/stderr.log" | tr "\r" "\n" | tail -5 >&2' ERR
table="$OUT/table.md"
echo "| query | train | descriptor | dim | bytes f32 / f16 | R@1 | R@5 | R@10 |" > "$table"
echo "|---|---|---|---|---|---|---|---|" >> "$table"
for pair in night_right:day_right day_right:night_right; do
  query="${pair%%:*}"; train="${pair##*:}"
  vocab="$OUT/vocab-$train.safetensors"
  [[ -f "$vocab" ]] || "$LOOPD" vocab build --backend disk-vlad --disk-max-side "$SIDE" \
      --images "$GP/$train" --out "$vocab" 2>>"$OUT/stderr.log"
  "$LOOPD" vocab whiten --backend disk-vlad --disk-max-side "$SIDE" --vocab "$vocab" \
      --images "$GP/$train" --dim "$DIMS" --regularizer "$REGS" --out "$OUT/pca-$train.bin" \
      2>>"$OUT/stderr.log" | tee "$OUT/whiten-$train.log"
  files=()
  IFS=, read -ra dims <<< "$DIMS"; IFS=, read -ra regs <<< "$REGS"
  for d in "${dims[@]}"; do for r in "${regs[@]}"; do
    if [[ ${#dims[@]} -eq 1 && ${#regs[@]} -eq 1 ]]; then files+=("$OUT/pca-$train.bin")
    else files+=("$OUT/pca-$train-d$d-r$r.bin"); fi
  done; done
  "$LOOPD" eval vpr --backend disk-vlad --disk-max-side "$SIDE" --vocab "$vocab" \
      --db "$GP/day_left" --query "$GP/$query" --gt "$GP/ground_truth_vprbench.csv" \
      --whitening "${files[@]}" 2>>"$OUT/stderr.log" | tee "$OUT/eval-$query.log"
  # "query DIR (N queries) [LABEL: D-D]: R@1 x%  R@5 y%  R@10 z%" -> one table row each.
  grep -a '^query' "$OUT/eval-$query.log" | awk -v q="$query" -v t="$train" '{
    match($0, /\[[^]]*\]/); lab = substr($0, RSTART + 1, RLENGTH - 2)
    n = split(lab, parts, ": "); dim = parts[n] + 0
    name = "raw"
    if (parts[1] != "raw") { r = parts[1]; sub(/.*-r/, "", r); sub(/\.bin$/, "", r); name = "pca, ε/λ₁ = " r }
    row = ""
    for (i = 1; i <= NF; i++) if ($i ~ /^R@/) row = row " | " $(i + 1)
    printf "| %s | %s | %s | %d | %d / %d%s |\n", q, t, name, dim, dim * 4, dim * 2, row
  }' >> "$table"
done
echo
cat "$table"
