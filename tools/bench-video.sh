#!/usr/bin/env bash
# Odometry on a video against the same frames as JPEG files: TUM fr1_rpy encoded by ffmpeg
# (H.264, libx264 at the given CRF, yuv420p, 30 fps; and FFV1, lossless), `loopd-client vo` on
# each and on the JPEG folder, ATE (Sim(3)-aligned, `loopd eval ate`) against the ground truth.
# The video's frame i is rgb.txt's frame i, so its trajectory is restamped with rgb.txt's times.
# Each input runs with the odometry seeds in $SEEDS (default "0 1 2"): its ATE moves by
# millimetres with any change of the input pixels, so one run says little.
#   usage: tools/bench-video.sh [OUT_DIR] [CRF ...]      (default: bench-video-out, CRF 23)
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-bench-video-out}"; shift || true
crfs=("${@:-23}")
target="${CARGO_TARGET_DIR:-target}/release"
shared="${LOOPD_SHARED:-../shared}"
tum="$shared/data/tum_fr1_rpy"
mkdir -p "$out"
awk '!/^#/ && NF {print "file '"'"'" d "/" $2 "'"'"'"}' d="$(cd "$tum" && pwd)" "$tum/rgb.txt" > "$out/list.txt"
awk '!/^#/ && NF {print $1}' "$tum/rgb.txt" > "$out/stamps.txt"
restamp() { # video trajectory -> rgb.txt stamps, by frame order
  paste -d' ' "$out/stamps.txt" <(awk '{ $1=""; print substr($0,2) }' "$1") | awk 'NF==8' > "$2"
}
seeds=(${SEEDS:-0 1 2})
ate() { "$target/loopd" eval ate --ref "$tum/groundtruth.txt" --est "$1" --format tum --align sim3 2>&1 \
  | awk '$1 == "rmse" {print $2}'; }
printf '| input | size | vo frames/s | ATE RMSE per seed (m) | mean |\n|---|---|---|---|---|\n'
run() { # name dataset size-path [vo args]
  local name="$1" ds="$2" sized="$3"; shift 3
  local t0 t1 ates=() secs=0
  for seed in "${seeds[@]}"; do
    t0=$(date +%s.%N)
    "$target/loopd-client" vo --dataset "$ds" "$@" --seed "$seed" --out "$out/$name-$seed.tum" >/dev/null 2>&1
    t1=$(date +%s.%N)
    secs=$(echo "$secs + $t1 - $t0" | bc -l)
    local est="$out/$name-$seed.tum"
    if [[ "$name" != jpeg ]]; then restamp "$est" "$out/$name-$seed.restamped.tum"; est="$out/$name-$seed.restamped.tum"; fi
    ates+=("$(ate "$est")")
  done
  local mean; mean=$(printf '%s\n' "${ates[@]}" | awk '{s += $1} END {printf "%.4f", s / NR}')
  printf '| %s | %s | %.1f | %s | %s |\n' "$name" "$(du -sh "$sized" | cut -f1)" \
    "$(echo "723 * ${#seeds[@]} / $secs" | bc -l)" "$(printf '%.4f ' "${ates[@]}")" "$mean"
}
run jpeg "$tum" "$tum/rgb"
ffmpeg -hide_banner -loglevel error -y -f concat -safe 0 -r 30 -i "$out/list.txt" -c:v ffv1 -pix_fmt bgr0 "$out/fr1_rpy_ffv1.mkv"
run ffv1 "$out/fr1_rpy_ffv1.mkv" "$out/fr1_rpy_ffv1.mkv" --calib "$tum/camera.txt"
for crf in "${crfs[@]}"; do
  ffmpeg -hide_banner -loglevel error -y -f concat -safe 0 -r 30 -i "$out/list.txt" -c:v libx264 -crf "$crf" -pix_fmt yuv420p "$out/fr1_rpy_h264_crf$crf.mp4"
  run "h264-crf$crf" "$out/fr1_rpy_h264_crf$crf.mp4" "$out/fr1_rpy_h264_crf$crf.mp4" --calib "$tum/camera.txt"
done
