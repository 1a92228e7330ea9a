#!/usr/bin/env bash
# Makes the bag fixtures of loopd-client's bag tests (tools/bags/make-bags.py: TUM fr1_rpy frames
# written as ROS 1 and ROS 2 bags by PyPI's `rosbags`) once per version of the script, and
# prints their folder. Needs the tools venv with rosbags and Pillow (tools/setup.sh installs them)
# and the shared TUM fr1_rpy folder.
#   usage: fixtures.sh PYTHON SHARED_DIR
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="$1"
shared="$2"
script="$here/make-bags.py"
key="$(sha256sum "$script" | cut -c1-12)"
cache="${LOOPD_CACHE:-$HOME/.cache/loopd}/bag-fixtures-$key"
if [[ ! -f "$cache/expected/frames.txt" ]]; then
  echo "bag fixtures: writing fr1_rpy bags to $cache" >&2
  rm -rf "$cache" "$cache.partial"
  "$python" "$script" "$shared/data/tum_fr1_rpy" "$cache" >&2
fi
echo "$cache"
