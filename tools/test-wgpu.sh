#!/usr/bin/env bash
# The wgpu backend against the CPU backend (DISK and LightGlue at 320×240, XFeat and LighterGlue at
# 320×256) on lavapipe, Mesa's software Vulkan driver, so it runs without a GPU. Builds burn's wgpu
# backend (about 14 min on 2 cores with a warm target directory), installs `mesa-vulkan-drivers`
# when it is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/setup.sh
if ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
    echo "installing mesa-vulkan-drivers (lavapipe)"
    apt-get install -y mesa-vulkan-drivers >/dev/null
fi
export LOOPD_REQUIRE_WGPU=1 LOOPD_REQUIRE_WEIGHTS=1
cargo test --release -p loopd-features --features wgpu --test wgpu_backend -- --nocapture "$@"
